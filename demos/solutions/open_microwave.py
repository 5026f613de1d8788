"""OpenMicrowave-v1: grip the handle bar from above, pull the door round its hinge, let go.

Keyframes: pre-grasp 0.10 m above the handle bar's top end (screw); down onto the bar
(screw); close the gripper; pulls along the door's arc to 25, 50, 72 and 92 degrees (screw
motions about the hinge axis that keep the grip fixed on the door); open the gripper; lift
0.08 m clear (screw).
"""

import sapien

from demos.solutions.hinged import grasp_pose, open_hinged
from maniskill_tasks.planner import Solver

ENV_ID = "OpenMicrowave-v1"

PRE_GRASP = 0.10  # m above the grip point
RETREAT = 0.08
ARC_DEG = (25, 50, 72, 92)


def solve(env, solver: Solver) -> None:
    grasp = grasp_pose(env)
    open_hinged(env, solver, [sapien.Pose(p=grasp.p + [0, 0, PRE_GRASP], q=grasp.q), grasp], ARC_DEG, RETREAT)
