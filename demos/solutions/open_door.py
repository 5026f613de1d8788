"""OpenDoor-v1: grip the handle bar from the robot's side, push the door round its hinge, let go.

Keyframes: back from the rest pose to the pre-grasp's x and height, turning the gripper to the
grasp orientation (screw; keeps the hand off the frame's post); the pre-grasp, 0.10 m back
from the handle along the approach axis (screw); onto the bar (screw); close the gripper;
pushes along the door's arc to 14, 27 and 40 degrees (screw motions about the hinge axis that
keep the grip fixed on the leaf); open the gripper; lift 0.04 m (screw), the open fingers sliding up
either side of the bar.
"""

import sapien

from demos.solutions.hinged import grasp_pose, open_hinged
from maniskill_tasks.planner import Solver

ENV_ID = "OpenDoor-v1"

PRE_GRASP = 0.10  # m back from the grip point along the approach axis
RETREAT = 0.04  # m straight up: the open fingers slide up either side of the bar, below the lintel
ARC_DEG = (14, 27, 40)


def solve(env, solver: Solver) -> None:
    grasp = grasp_pose(env)
    pre = grasp * sapien.Pose(p=[0, 0, -PRE_GRASP])
    tcp = env.unwrapped.agent.tcp.pose.sp
    open_hinged(env, solver, [sapien.Pose(p=[pre.p[0], tcp.p[1], pre.p[2]], q=grasp.q), pre, grasp], ARC_DEG, RETREAT)
