from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

from maniskill_tasks.base import TABLE_TOP_Z
from maniskill_tasks.household.hinged import DOWN_Q, Box, HingedConfig, HingedModel, HingedTaskEnv

BODY = (0.72, 0.76, 0.8)
DOOR = (0.95, 0.95, 0.93)
HANDLE = (0.15, 0.15, 0.17)
SEAL = (0.35, 0.37, 0.4)


@dataclass(frozen=True)
class FridgeGeometry:
    width: float = 0.28
    """outer size along the object's y (m)"""
    depth: float = 0.26
    """size of the cabinet along the object's x, doors excluded (m)"""
    height: float = 0.40
    """outer height (m)"""
    wall: float = 0.015
    """wall thickness of the cabinet (m)"""
    split: float = 0.18
    """height of the gap between the fixed lower door and the hinged upper door (m)"""
    door_thickness: float = 0.025
    """door slab thickness (m)"""
    handle_standoff: float = 0.06
    """gap between the upper door's front face and its handle bar (m); room for the wrist camera,
    which faces the door in the grasp"""
    handle_size: float = 0.02
    """square cross-section side of the vertical handle bar (m)"""
    handle_bottom: float = 0.20
    """height of the handle bar's lower end above the table (m)"""
    handle_length: float = 0.13
    """length of the handle bar (m)"""
    handle_inset: float = 0.03
    """distance from the door's free edge to the handle bar's axis (m)"""
    grasp_depth: float = 0.02
    """the gripper's TCP grips the bar this far below its top end (m)"""
    max_angle: float = 1.75
    """upper limit of the door joint (rad)"""


ENV_ID = "OpenFridge-v1"


@register_env(ENV_ID, max_episode_steps=500)
class OpenFridgeEnv(HingedTaskEnv):
    """**Task Description:**
    Open the fridge (RLBench ``open_fridge``): a table-top fridge (0.28 wide, 0.285 deep with
    its doors, 0.40 m tall) stands on the robot's right facing the robot, with a fixed lower
    door and a hinged upper door, hinged on a vertical axis at its right edge (the robot's -y
    side), a dark vertical handle bar near its free edge. Grip the handle and swing the upper
    door open towards the robot.

    **Randomizations:**
    - the fridge's centre is drawn in x in [0.10, 0.16], y in [-0.32, -0.27] (on the table; clear
      of the arm's rest pose)
    - its yaw is uniform in [-pi/8, pi/8] (RLBench: [-pi/4, pi/4])
    - the upper door starts closed (joint angle 0); joint damping 0.25 N m s/rad, friction
      0.02; the door swings up to 1.75 rad

    **Success Conditions:**
    - the upper door's joint angle exceeds 30 degrees (0.524 rad; RLBench's ``JointCondition``
      on ``top_joint``)
    """

    INSTRUCTION_TEMPLATES = ("open the {}", "open the {} door", "grip the handle and swing the {} door open")
    OBJECT_NAME = "fridge"
    MAX_DECISIONS = 11
    WORKSPACE_BOUNDS = (-0.42, -0.63, TABLE_TOP_Z + 0.005, 0.14, 0.17, 0.60)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = HingedConfig(
        spawn_x=(0.10, 0.16),
        spawn_y=(-0.32, -0.27),
        yaw=np.pi / 8,
        open_angle=np.deg2rad(30),
        damping=0.25,
        friction=0.02,
        door_density=300.0,
    )
    geometry = FridgeGeometry()

    def _model(self) -> HingedModel:
        g = self.geometry
        d, w, h, t = g.depth / 2, g.width / 2, g.height, g.wall
        dt = g.door_thickness / 2
        lower_h = g.split - 0.005
        body = (
            Box((0, 0, t / 2), (d, w, t / 2), BODY),
            Box((0, 0, h - t / 2), (d, w, t / 2), BODY),
            Box((d - t / 2, 0, h / 2), (t / 2, w, h / 2 - t), BODY),
            *(Box((0, s * (w - t / 2), h / 2), (d - t, t / 2, h / 2 - t), BODY) for s in (-1, 1)),
            Box((0, 0, g.split), (d - t, w - t, t / 2), BODY),  # shelf between the compartments
            # the fixed lower door with its own (short) handle
            Box((-d - dt, 0, lower_h / 2 + 0.005), (dt, w - 0.002, lower_h / 2 - 0.004), DOOR),
            Box((-d - 2 * dt - 0.001, 0, g.split + 0.001), (0.001, w, 0.004), SEAL, collision=False),
            Box((-d - 2 * dt - 0.012, w - g.handle_inset, lower_h - 0.05), (0.012, 0.01, 0.04), HANDLE),
        )
        door_w = g.width
        upper_h = h - g.split
        bar_x = -dt - g.handle_standoff - g.handle_size / 2
        bar_y = door_w - g.handle_inset
        zc = g.split + upper_h / 2  # door link origin: on the hinge at the upper door's mid-height
        bar_z = g.handle_bottom + g.handle_length / 2 - zc
        top = bar_z + g.handle_length / 2
        door = (
            Box((0, door_w / 2, 0), (dt, door_w / 2 - 0.002, upper_h / 2 - 0.004), DOOR),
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
        # width); this orientation (wrist camera towards the door, not the flipped one) leaves
        # the Panda's last joint room for the door's counter-clockwise turn
        grip = (bar_x, bar_y, top - g.grasp_depth)
        return HingedModel(
            body=body,
            door=door,
            hinge=(-d - dt, -w, zc),
            axis=(0, 0, 1),
            limits=(0.0, g.max_angle),
            handle=grip,
            grasp=sapien.Pose(p=list(grip), q=list(DOWN_Q)),
        )
