"""ToiletSeatUp-v1: grip the lip on the seat's front edge, lift the seat past upright, let go.

Keyframes: pre-grasp 0.08 m straight above the lip (screw); down onto the lip, the open
fingers passing either side of it (screw); close the gripper; lifts along the seat's arc to
25, 50, 75 and 96 degrees (screw motions about the hinge axis that keep the grip fixed on the
seat); open the gripper (the seat, past upright, settles back towards its stop at 100
degrees); lift 0.05 m (screw; backing off along the approach axis would reach further beyond
the hinge than the arm comfortably goes).
"""

import sapien

from demos.solutions.hinged import grasp_pose, open_hinged
from maniskill_tasks.planner import Solver

ENV_ID = "ToiletSeatUp-v1"

PRE_GRASP = 0.08  # m straight above the grip point
RETREAT = 0.05  # m straight up; the open fingers clear the lip on either side
ARC_DEG = (25, 50, 75, 96)


def solve(env, solver: Solver) -> None:
    grasp = grasp_pose(env)
    open_hinged(env, solver, [sapien.Pose(p=grasp.p + [0, 0, PRE_GRASP], q=grasp.q), grasp], ARC_DEG, RETREAT)
