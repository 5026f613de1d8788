"""PhoneOnBase-v1: grasp the handset across its width, carry it over the base, lay it in the cradle.

Keyframes: above the handset (screw); down to the grasp (screw); close; lift
(screw); over the cradle with the handset turned to the base's yaw (screw); down until
the handset is just above the cradle floor (screw); open; up clear of it (screw).
"""

import numpy as np
import sapien

from maniskill_tasks.planner import Solver, down_pose

GRASP_ABOVE_CENTRE = 0.003  # TCP above the handset's centre: the fingertips stay off the table
APPROACH = 0.08  # pre-grasp and retreat height above the grasp (m)
CARRY_HEIGHT = 0.12  # TCP height while carrying (m)
DROP = 0.004  # the handset is released this far above the cradle floor (m)

ENV_ID = "PhoneOnBase-v1"


def _wrap_half_turn(a: float) -> float:
    """``a`` moved by multiples of pi into [-pi/2, pi/2): the gripper is symmetric under a half turn."""
    return float((a + np.pi / 2) % np.pi - np.pi / 2)


def _yaw(pose: sapien.Pose) -> float:
    x = pose.to_transformation_matrix()[:3, 0]
    return float(np.arctan2(x[1], x[0]))


def _down_yaw(pose: sapien.Pose) -> float:
    """The ``yaw`` of ``down_pose`` that gives ``pose``'s closing (y) axis, in (-pi, pi]."""
    y = pose.to_transformation_matrix()[:3, 1]
    return float(np.arctan2(y[0], -y[1]))


def _yaw_quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def solve(env, solver: Solver) -> None:
    e = env.unwrapped
    phone = e.phone.pose.sp
    grasp_yaw = _wrap_half_turn(_yaw(phone))
    grasp = down_pose(phone.p + [0, 0, GRASP_ABOVE_CENTRE], grasp_yaw)
    solver.screw(down_pose(grasp.p + [0, 0, APPROACH], grasp_yaw))
    solver.screw(grasp)
    solver.close_gripper()
    solver.screw(down_pose([*grasp.p[:2], CARRY_HEIGHT], grasp_yaw))

    # where the TCP must be for the handset (as it is held now) to lie in the cradle
    tcp_to_phone = e.agent.tcp.pose.sp.inv() * e.phone.pose.sp
    base_yaw = _yaw(e.base.pose.sp)
    cradle = e.cradle_pose().sp.p + [0, 0, DROP]
    candidates = []
    for turn in (0.0, np.pi):  # the handset fits the cradle either way round
        goal = sapien.Pose(cradle, _yaw_quat(base_yaw + turn))
        candidates.append(goal * tcp_to_phone.inv())
    # keep the one with the wrist nearer its middle (the yaw of down_pose nearer 0)
    place = min(candidates, key=lambda t: abs(_down_yaw(t)))
    solver.screw(sapien.Pose([*place.p[:2], CARRY_HEIGHT], place.q))
    solver.screw(place)
    solver.open_gripper()
    solver.screw(sapien.Pose(place.p + [0, 0, APPROACH], place.q))
