from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

from maniskill_tasks.base import TABLE_TOP_Z
from maniskill_tasks.household.hinged import Box, HingedConfig, HingedModel, HingedTaskEnv, frame_quat

FRAME = (0.35, 0.22, 0.12)
SILL = (0.45, 0.45, 0.47)
DOOR = (0.86, 0.74, 0.55)
HANDLE = (0.12, 0.12, 0.14)


@dataclass(frozen=True)
class DoorGeometry:
    door_width: float = 0.30
    """width of the door leaf (m)"""
    door_height: float = 0.56
    """height of the door leaf (m)"""
    door_thickness: float = 0.02
    """thickness of the door leaf (m)"""
    floor_gap: float = 0.02
    """height of the leaf's lower edge above the table, the sill's top (m)"""
    post_width: float = 0.025
    """width of the frame's posts and lintel (m)"""
    frame_depth: float = 0.03
    """depth of the frame along the door's normal (m)"""
    gap: float = 0.005
    """gap between the leaf and the frame (m)"""
    handle_standoff: float = 0.035
    """gap between the leaf's front face and the handle bar (m)"""
    handle_size: float = 0.02
    """square cross-section side of the vertical handle bar (m)"""
    handle_bottom: float = 0.16
    """height of the handle bar's lower end above the table (m)"""
    handle_length: float = 0.14
    """length of the handle bar (m)"""
    handle_inset: float = 0.13
    """distance from the leaf's free edge to the handle bar's axis (m); leaves the gripper's hand
    (0.1 m each side of the fingers) and the forearm clear of the frame's post"""
    grasp_depth: float = 0.03
    """the gripper's TCP grips the bar this far below its top end (m)"""
    grasp_pitch: float = np.deg2rad(50)
    """the gripper approaches the bar from the robot's side, pointing this far below horizontal
    (rad): it keeps the wrist and forearm well in front of the frame"""
    max_angle: float = 1.6
    """upper limit of the door joint (rad)"""


ENV_ID = "OpenDoor-v1"


@register_env(ENV_ID, max_episode_steps=500)
class OpenDoorEnv(HingedTaskEnv):
    """**Task Description:**
    Grip the handle and push the door open (RLBench ``open_door``): a door leaf (0.30 x 0.56 m)
    in a frame (two posts, lintel and sill) stands on the table to the robot's right, facing
    the robot, hinged on a vertical axis at its left edge (the robot's +y side) and opening
    away from the robot; a dark vertical handle bar sits on the robot's side of the leaf, 0.13
    m from its free edge.

    **Randomizations:**
    - the doorway's centre is drawn in x in [-0.04, 0.02], y in [-0.30, -0.26] (on the table;
      the frame stays clear of the arm's rest pose)
    - its yaw is uniform in [-pi/8, pi/8] (RLBench: [-pi/4, pi/4])
    - the door starts closed (joint angle 0); joint damping 0.4 N m s/rad, friction 0.02; the
      leaf swings up to 1.6 rad. RLBench's handle, which must be turned to unlock the door, is
      a fixed bar here

    **Success Conditions:**
    - the door's joint angle exceeds 25 degrees (0.436 rad; RLBench's ``JointCondition`` on
      ``door_frame_joint``)
    """

    INSTRUCTION_TEMPLATES = ("open the {}", "grip the handle and push the {} open", "push the {} open")
    OBJECT_NAME = "door"
    MAX_DECISIONS = 11
    WORKSPACE_BOUNDS = (-0.28, -0.47, TABLE_TOP_Z + 0.005, 0.21, 0.17, 0.50)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = HingedConfig(
        spawn_x=(-0.04, 0.02),
        spawn_y=(-0.30, -0.26),
        yaw=np.pi / 8,
        open_angle=np.deg2rad(25),
        damping=0.4,
        friction=0.02,
        door_density=300.0,
    )
    geometry = DoorGeometry()

    def _model(self) -> HingedModel:
        g = self.geometry
        w = g.door_width / 2
        inner = w + g.gap  # half width of the doorway
        top = g.floor_gap + g.door_height + g.gap  # underside of the lintel
        fd, pw = g.frame_depth / 2, g.post_width
        body = (
            *(Box((0, s * (inner + pw / 2), (top + pw) / 2), (fd, pw / 2, (top + pw) / 2), FRAME) for s in (-1, 1)),
            Box((0, 0, top + pw / 2), (fd, inner + pw, pw / 2), FRAME),
            Box((0, 0, g.floor_gap / 2), (0.06, inner + pw, g.floor_gap / 2 - 0.001), SILL),
        )
        dt = g.door_thickness / 2
        hz = g.floor_gap + g.door_height / 2  # door link origin: on the hinge at the leaf's mid-height
        bar_x = -dt - g.handle_standoff - g.handle_size / 2
        bar_y = -(g.door_width - g.handle_inset)
        bar_z = g.handle_bottom + g.handle_length / 2 - hz
        bar_top = bar_z + g.handle_length / 2
        door = (
            Box((0, -w, 0), (dt, w, g.door_height / 2), DOOR),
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
        # TCP pointing at the bar from the robot's side and above, fingers closing across the bar
        # (the leaf's width): the bar lies in the plane of the finger pads
        grip = (bar_x, bar_y, bar_top - g.grasp_depth)
        c, s = np.cos(g.grasp_pitch), np.sin(g.grasp_pitch)
        q = frame_quat([s, 0, c], [0, -1, 0], [c, 0, -s])
        return HingedModel(
            body=body,
            door=door,
            hinge=(0.0, w, hz),
            axis=(0, 0, 1),
            limits=(0.0, g.max_angle),
            handle=grip,
            grasp=sapien.Pose(p=list(grip), q=list(q)),
        )
