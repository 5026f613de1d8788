"""ReachTarget-v1: one move, TCP into the target ball's centre, pointing down."""

from maniskill_tasks.planner import Solver, down_pose

ENV_ID = "ReachTarget-v1"


def solve(env, solver: Solver) -> None:
    centre = env.unwrapped.target.pose.sp.p
    solver.rrt(down_pose(centre))
