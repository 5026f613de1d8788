from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

from maniskill_tasks.base import TABLE_TOP_Z
from maniskill_tasks.household.hinged import DOWN_FLIPPED_Q, Box, HingedConfig, HingedModel, HingedTaskEnv

BODY = (0.92, 0.92, 0.9)
PANEL = (0.25, 0.25, 0.28)
DOOR = (0.18, 0.18, 0.2)
GLASS = (0.05, 0.06, 0.08)
HANDLE = (0.85, 0.55, 0.15)


@dataclass(frozen=True)
class MicrowaveGeometry:
    width: float = 0.38
    """outer size along the object's y (m)"""
    depth: float = 0.28
    """outer size along the object's x (m)"""
    height: float = 0.22
    """outer height (m)"""
    wall: float = 0.015
    """wall thickness of the cavity (m)"""
    panel_width: float = 0.10
    """width of the control panel beside the door, on the object's -y side (m)"""
    door_thickness: float = 0.02
    """door slab thickness (m)"""
    handle_standoff: float = 0.04
    """gap between the door's front face and the handle bar (m)"""
    handle_size: float = 0.02
    """square cross-section side of the vertical handle bar (m)"""
    handle_length: float = 0.15
    """length of the handle bar (m)"""
    handle_z: float = 0.115
    """height of the handle bar's centre above the table (m)"""
    grasp_depth: float = 0.02
    """the gripper's TCP grips the bar this far below its top end (m)"""
    handle_inset: float = 0.03
    """distance from the door's free edge to the handle bar's axis (m)"""
    max_angle: float = 1.9
    """upper limit of the door joint (rad)"""


ENV_ID = "OpenMicrowave-v1"


@register_env(ENV_ID, max_episode_steps=500)
class OpenMicrowaveEnv(HingedTaskEnv):
    """**Task Description:**
    Open the microwave on the table (RLBench ``open_microwave``): a microwave (0.38 x 0.28 x
    0.22 m) faces the robot, its door hinged on a vertical axis at the door's left edge (the
    robot's +y side), an orange vertical handle bar near its free edge, a dark control panel
    beside it. Grip the handle and pull the door round towards the robot.

    **Randomizations:**
    - the microwave's centre is drawn in x in [0.30, 0.36], y in [-0.04, 0.08] (on the table)
    - its yaw is uniform in [-pi/8, pi/8] (RLBench's base rotation bounds)
    - the door starts closed (joint angle 0); joint damping 0.2 N m s/rad, friction 0.02; the
      door swings up to 1.9 rad

    **Success Conditions:**
    - the door's joint angle exceeds 80 degrees (1.396 rad; RLBench's ``JointCondition`` on
      ``microwave_door_joint``)
    """

    INSTRUCTION_TEMPLATES = ("open the {}", "open the {} door", "pull the {} door open")
    OBJECT_NAME = "microwave"
    MAX_DECISIONS = 11
    WORKSPACE_BOUNDS = (-0.28, -0.27, TABLE_TOP_Z + 0.005, 0.29, 0.55, 0.42)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = HingedConfig(
        spawn_x=(0.30, 0.36),
        spawn_y=(-0.04, 0.08),
        yaw=np.pi / 8,
        open_angle=np.deg2rad(80),
        damping=0.2,
        friction=0.02,
        door_density=400.0,
    )
    geometry = MicrowaveGeometry()

    def _model(self) -> HingedModel:
        g = self.geometry
        d, w, h, t = g.depth / 2, g.width / 2, g.height, g.wall
        door_w = g.width - g.panel_width
        panel_y = -w + g.panel_width / 2
        body = (
            Box((0, 0, t / 2), (d, w, t / 2), BODY),
            Box((0, 0, h - t / 2), (d, w, t / 2), BODY),
            Box((d - t / 2, 0, h / 2), (t / 2, w, h / 2 - t), BODY),
            Box((0, w - t / 2, h / 2), (d - t, t / 2, h / 2 - t), BODY),
            Box((0, panel_y, h / 2), (d, g.panel_width / 2, h / 2 - t), BODY),
            Box(
                (-d - 0.001, panel_y, 0.72 * h),
                (0.001, g.panel_width / 2 - 0.015, 0.025),
                PANEL,
                collision=False,
            ),
            *(
                Box((-d - 0.002, panel_y + dy, 0.4 * h), (0.002, 0.012, 0.012), PANEL, collision=False)
                for dy in (-0.02, 0.02)
            ),
        )
        dt = g.door_thickness / 2
        bar_x = -dt - g.handle_standoff - g.handle_size / 2
        bar_y = -door_w + g.handle_inset
        bar_z = g.handle_z - h / 2  # door link origin: on the hinge at mid-height
        top = bar_z + g.handle_length / 2
        door = (
            Box((0, -door_w / 2, 0), (dt, door_w / 2 - 0.002, h / 2 - 0.004), DOOR),
            Box(
                (-dt - 0.001, -door_w / 2 - 0.02, 0),
                (0.001, door_w / 2 - 0.05, h / 2 - 0.035),
                GLASS,
                collision=False,
            ),
            Box((bar_x, bar_y, bar_z), (g.handle_size / 2, g.handle_size / 2, g.handle_length / 2), HANDLE),
            *(
                Box(
                    (-dt - g.handle_standoff / 2, bar_y, bar_z + s * (g.handle_length / 2 - 0.015)),
                    (g.handle_standoff / 2, 0.006, 0.008),
                    HANDLE,
                )
                for s in (-1, 1)
            ),
        )
        # TCP pointing down onto the bar's top end, fingers closing across the bar (the door's
        # width); the flipped orientation leaves the wrist room for the door's clockwise turn
        grip = (bar_x, bar_y, top - g.grasp_depth)
        return HingedModel(
            body=body,
            door=door,
            hinge=(-d - dt, w, h / 2),
            axis=(0, 0, -1),
            limits=(0.0, g.max_angle),
            handle=grip,
            grasp=sapien.Pose(p=list(grip), q=list(DOWN_FLIPPED_Q)),
        )
