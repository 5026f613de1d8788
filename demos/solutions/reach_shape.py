"""ReachShape-v1: one move, TCP hovering 1 cm above the target shape's top face."""

from maniskill_tasks.planner import Solver, down_pose

ENV_ID = "ReachShape-v1"


def solve(env, solver: Solver) -> None:
    hover = env.unwrapped.target_hover_point()[0].cpu().numpy()
    solver.rrt(down_pose(hover))
