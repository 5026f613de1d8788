"""OpenFridge-v1: grip the upper door's handle bar from above, swing the door open, let go.

Keyframes: lift straight up to 0.05 m above the fridge's top, turning the gripper to the
grasp orientation (screw; a straight move from the rest pose would sweep the hand through the
handle and the door's edge); across to 0.10 m above the handle bar's top end (screw); down
onto the bar (screw); close the gripper; pulls along the door's arc to 20, 38 and 55 degrees
(screw motions about the hinge axis that keep the grip fixed on the door); open the gripper;
lift clear (screw).
"""

import sapien

from demos.solutions.hinged import grasp_pose, open_hinged
from maniskill_tasks.planner import Solver

ENV_ID = "OpenFridge-v1"

CLEARANCE = 0.05  # m above the fridge's top while crossing to the handle
RETREAT = 0.08
ARC_DEG = (20, 38, 55)


def solve(env, solver: Solver) -> None:
    grasp = grasp_pose(env)
    safe_z = env.unwrapped.geometry.height + CLEARANCE
    tcp = env.unwrapped.agent.tcp.pose.sp
    approach = [
        sapien.Pose(p=[tcp.p[0], tcp.p[1], safe_z], q=grasp.q),
        sapien.Pose(p=[grasp.p[0], grasp.p[1], safe_z], q=grasp.q),
        grasp,
    ]
    open_hinged(env, solver, approach, ARC_DEG, RETREAT)
