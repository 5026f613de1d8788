from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from mani_skill.utils.registration import register_env

from maniskill_tasks.base import TABLE_TOP_Z
from maniskill_tasks.household.hinged import (
    Box,
    Cylinder,
    HingedConfig,
    HingedModel,
    HingedTaskEnv,
    frame_quat,
)

PORCELAIN = (0.95, 0.95, 0.96)
SEAT = (0.55, 0.72, 0.85)
LIP = (0.12, 0.2, 0.35)
HINGE = (0.6, 0.6, 0.62)


@dataclass(frozen=True)
class ToiletGeometry:
    bowl_radius: float = 0.075
    """radius of the bowl's pedestal (m)"""
    bowl_height: float = 0.115
    """height of the bowl's rim above the table (m)"""
    seat_length: float = 0.155
    """length of the seat (lid closed on it) from the hinge to its front edge (m)"""
    seat_width: float = 0.16
    """width of the seat (m)"""
    seat_thickness: float = 0.015
    """thickness of the seat (m)"""
    lip_offset: float = 0.02
    """the grip lip's axis runs this far in front of the seat's front edge (m)"""
    lip_radius: float = 0.009
    """radius of the grip lip along the seat's front edge (m)"""
    lip_half_length: float = 0.04
    """half length of the grip lip (m)"""
    tank_depth: float = 0.06
    """depth of the cistern behind the hinge (m)"""
    tank_height: float = 0.13
    """height of the cistern (m)"""
    grasp_pitch: float = np.deg2rad(45)
    """the gripper approaches the lip from the front, pointing this far below horizontal (rad)"""
    max_angle: float = 1.75
    """upper limit of the seat joint (rad): past upright, where the seat rests"""


ENV_ID = "ToiletSeatUp-v1"


@register_env(ENV_ID, max_episode_steps=500)
class ToiletSeatUpEnv(HingedTaskEnv):
    """**Task Description:**
    Grip the edge of the toilet seat and lift it up to an upright position (RLBench
    ``toilet_seat_up``): a small toilet (bowl, cistern) stands on the robot's left, facing the
    robot's centre line (-y), with its seat down, lid closed on it (one hinged plate, 0.155 x
    0.16 m, hinged at the back on a horizontal axis); a dark grip lip runs along the seat's
    front edge. (Side-on rather than facing the robot as in RLBench: lifting a seat that faces
    the Panda would end with its wrist beyond the hinge, out of reach, or start it folded
    against its own base.)

    **Randomizations:**
    - the bowl's centre is drawn in x in [-0.15, -0.05], y in [0.18, 0.24] (on the table)
    - its yaw is uniform in [pi/2 - pi/8, pi/2 + pi/8] (pi/2: facing -y)
    - the seat starts down (joint angle 0); joint damping 0.3 N m s/rad, friction 0.02; the
      joint's upper limit is 1.75 rad (100 degrees), where the lifted seat rests past upright

    **Success Conditions:**
    - the seat's joint angle exceeds 1.40 rad (80 degrees; RLBench's ``JointCondition`` on
      ``toilet_seat_up_revolute_joint``)
    """

    INSTRUCTION_TEMPLATES = (
        "lift the {} up",
        "put the {} up",
        "raise the {}",
        "grip the edge of the {} and lift it up to an upright position",
    )
    OBJECT_NAME = "toilet seat"
    MAX_DECISIONS = 11
    WORKSPACE_BOUNDS = (-0.30, -0.03, TABLE_TOP_Z + 0.005, 0.10, 0.46, 0.51)
    """The crop fitted to this task's keyframes (:mod:`maniskill_tasks.household`)."""
    cfg = HingedConfig(
        spawn_x=(-0.15, -0.05),
        spawn_y=(0.18, 0.24),
        yaw=np.pi / 8,
        base_yaw=np.pi / 2,
        open_angle=1.40,
        damping=0.3,
        friction=0.02,
        door_density=400.0,
    )
    geometry = ToiletGeometry()

    def _model(self) -> HingedModel:
        g = self.geometry
        r, hb = g.bowl_radius, g.bowl_height
        st = g.seat_thickness / 2
        xh, zh = r + 0.005, hb + st + 0.002  # hinge: behind the bowl, at the seat's mid-thickness
        tank_x = xh + 0.03 + g.tank_depth / 2
        body = (
            Cylinder((0, 0, hb / 2), r, hb / 2, "z", PORCELAIN),
            Box((xh - r / 2, 0, hb / 2), (r / 2 + 0.005, r, hb / 2), PORCELAIN),  # back half: up to the hinge
            Box((tank_x, 0, g.tank_height / 2), (g.tank_depth / 2, 0.085, g.tank_height / 2), PORCELAIN),
            Box((xh + 0.015, 0, hb + 0.01), (0.02, 0.06, 0.01), PORCELAIN),  # hinge block
            *(Cylinder((xh, s * 0.05, zh), 0.008, 0.012, "y", HINGE, collision=False) for s in (-1, 1)),
        )
        lip_x = -g.seat_length - g.lip_offset
        seat = (
            Box((-g.seat_length / 2, 0, 0), (g.seat_length / 2, g.seat_width / 2, st), SEAT),
            Cylinder((lip_x, 0, 0), g.lip_radius, g.lip_half_length, "y", LIP),
            *(
                Box(
                    (-g.seat_length - g.lip_offset / 2, s * (g.lip_half_length - 0.006), 0),
                    (g.lip_offset / 2, 0.006, 0.005),
                    LIP,
                )
                for s in (-1, 1)
            ),
        )
        # TCP on the lip's axis, pointing forward-down at it; fingers close across the lip in the
        # vertical plane (TCP x along the lip, towards the seat's right: the Panda's wrist turns
        # the least from its rest pose with the toilet on the robot's left)
        c, s = np.cos(g.grasp_pitch), np.sin(g.grasp_pitch)
        q = frame_quat([0, -1, 0], [-s, 0, -c], [c, 0, -s])
        return HingedModel(
            body=body,
            door=seat,
            hinge=(xh, 0.0, zh),
            axis=(0, 1, 0),
            limits=(0.0, g.max_angle),
            handle=(lip_x, 0.0, 0.0),
            grasp=sapien.Pose(p=[lip_x, 0, 0], q=list(q)),
        )
