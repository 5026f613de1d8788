"""OpenMicrowave-v1: grip the handle bar from above, pull the door round its hinge, let go.

Keyframes: pre-grasp 0.10 m above the handle bar's top end (screw); down onto the bar
(screw); close the gripper; pulls along the door's arc to 25, 50, 72 and 92 degrees (screw
motions about the hinge axis that keep the grip fixed on the door); open the gripper; lift
0.08 m clear (screw).
"""

import numpy as np
import sapien

from maniskill_tasks.planner import Solver

ENV_ID = "OpenMicrowave-v1"

PRE_GRASP = 0.10  # m above the grip point
RETREAT = 0.08
ARC_DEG = (25, 50, 72, 92)


def solve(env, solver: Solver) -> None:
    e = env.unwrapped
    grasp = e.door_pose_at(0.0) * e.model.grasp
    solver.screw(sapien.Pose(p=grasp.p + [0, 0, PRE_GRASP], q=grasp.q))
    solver.screw(grasp)
    solver.close_gripper()
    tcp_in_door = e.door_link.pose.sp.inv() * e.agent.tcp.pose.sp
    for deg in ARC_DEG:
        solver.screw(e.tcp_on_arc(tcp_in_door, np.deg2rad(deg)))
    solver.open_gripper()
    tcp = e.agent.tcp.pose.sp
    solver.screw(sapien.Pose(p=tcp.p + [0, 0, RETREAT], q=tcp.q))
