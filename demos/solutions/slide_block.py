"""SlideBlockToColorTarget-v1: close the gripper, go behind the block, push it onto the target.

Keyframes: close gripper; above the pre-push point (RRTConnect); down to pushing height
(screw); push along the block->target line until the block's centre is on the target
centre (screw); lift clear (screw) so that the block rests.
"""

import numpy as np

from maniskill_tasks.planner import PlanningFailed, Solver, down_pose

PUSH_HEIGHT = 0.02  # TCP height while pushing (block half size is 0.025)
FINGER_HALF_THICKNESS = 0.012  # from the TCP to the finger face that touches the block
APPROACH_HEIGHT = 0.08

ENV_ID = "SlideBlockToColorTarget-v1"


def solve(env, solver: Solver) -> None:
    e = env.unwrapped
    block = e.block.pose.sp.p
    target = e.target_pose().p[0].cpu().numpy()
    d = target[:2] - block[:2]
    dist = float(np.linalg.norm(d))
    u = d / dist
    # finger plates face the push direction; the gripper is symmetric under a half turn,
    # so take the yaw nearest the current one (the other one can hit joint 7's limit)
    yaw = float(np.arctan2(u[1], u[0])) + np.pi / 2
    tcp_x = e.agent.tcp.pose.to_transformation_matrix()[0, :3, 0].cpu().numpy()
    current = float(np.arctan2(tcp_x[1], tcp_x[0]))
    yaw = min((yaw + k * np.pi for k in (-2, -1, 0, 1, 2)), key=lambda a: abs(np.angle(np.exp(1j * (a - current)))))
    back = e.cfg.block_half_size + FINGER_HALF_THICKNESS + 0.02
    start = block[:2] - u * back
    end = target[:2] - u * (e.cfg.block_half_size + FINGER_HALF_THICKNESS)
    solver.close_gripper()
    solver.rrt(down_pose([*start, APPROACH_HEIGHT], yaw))
    _screw_or_rrt(solver, down_pose([*start, PUSH_HEIGHT], yaw))
    _screw_or_rrt(solver, down_pose([*end, PUSH_HEIGHT], yaw))
    solver.screw(down_pose([*(end - u * 0.02), APPROACH_HEIGHT], yaw))


def _screw_or_rrt(solver: Solver, pose) -> None:
    """A straight screw move; RRTConnect when the straight line has no IK solution."""
    try:
        solver.screw(pose)
    except PlanningFailed:
        solver.rrt(pose)
