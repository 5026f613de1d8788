"""ToiletSeatUp-v1: grip the lip on the seat's front edge, lift the seat past upright, let go.

Keyframes: pre-grasp 0.08 m straight above the lip (screw); down onto the lip, the open
fingers passing either side of it (screw); close the gripper; lifts along the seat's arc to
25, 50, 75 and 96 degrees (screw motions about the hinge axis that keep the grip fixed on the
seat); open the gripper (the seat, past upright, settles back towards its stop at 100
degrees); lift 0.05 m (screw; backing off along the approach axis would reach further beyond
the hinge than the arm comfortably goes).
"""

import numpy as np
import sapien

from maniskill_tasks.planner import Solver

ENV_ID = "ToiletSeatUp-v1"

PRE_GRASP = 0.08  # m straight above the grip point
RETREAT = 0.05  # m straight up; the open fingers clear the lip on either side
ARC_DEG = (25, 50, 75, 96)


def solve(env, solver: Solver) -> None:
    e = env.unwrapped
    grasp = e.door_pose_at(0.0) * e.model.grasp
    solver.screw(sapien.Pose(p=grasp.p + [0, 0, PRE_GRASP], q=grasp.q))
    solver.screw(grasp)
    solver.close_gripper()
    tcp_in_seat = e.door_link.pose.sp.inv() * e.agent.tcp.pose.sp
    for deg in ARC_DEG:
        solver.screw(e.tcp_on_arc(tcp_in_seat, np.deg2rad(deg)))
    solver.open_gripper()
    tcp = e.agent.tcp.pose.sp
    solver.screw(sapien.Pose(p=tcp.p + [0, 0, RETREAT], q=tcp.q))
