"""The skeleton every hinged-leaf solution shares (doors, the microwave, the fridge, the toilet seat).

Approach the handle by screw motions ending on the grasp pose, close the gripper, push or pull
the leaf round its hinge (screw motions along the arc that keep the grip fixed on the leaf),
open the gripper, lift straight up. A task's solution picks only its approach and angles.
This module defines no ``ENV_ID``, so :mod:`demos.solutions` registers nothing from it.
"""

import numpy as np
import sapien

from maniskill_tasks.planner import Solver


def grasp_pose(env) -> sapien.Pose:
    """The handle grasp of the closed leaf (the task model's ``grasp`` in the leaf's frame at 0 degrees)."""
    e = env.unwrapped
    return e.door_pose_at(0.0) * e.model.grasp


def open_hinged(env, solver: Solver, approach: list[sapien.Pose], arc_deg: tuple[float, ...], retreat: float) -> None:
    """Screw through ``approach`` (its last pose the grasp), grip, turn the leaf to each of ``arc_deg``
    degrees, let go and lift ``retreat`` m."""
    e = env.unwrapped
    for pose in approach:
        solver.screw(pose)
    solver.close_gripper()
    tcp_in_leaf = e.door_link.pose.sp.inv() * e.agent.tcp.pose.sp
    for deg in arc_deg:
        solver.screw(e.tcp_on_arc(tcp_in_leaf, np.deg2rad(deg)))
    solver.open_gripper()
    tcp = e.agent.tcp.pose.sp
    solver.screw(sapien.Pose(p=tcp.p + [0, 0, retreat], q=tcp.q))
