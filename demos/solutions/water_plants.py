"""WaterPlants-v1: grasp the can's handle bar from above, carry it beside the plant, tilt it over the pot.

Keyframes: above the handle (screw); down to the bar (screw); close; lift (screw);
to the pouring spot beside the plant, the can upright with its spout turned toward the
plant across the line from the robot to the pot (screw); tilt the can 60 degrees about
the grasp so that the spout's tip comes over the pot's centre (screw: a pure rotation
about the TCP).
"""

import numpy as np
import sapien

from maniskill_tasks.planner import Solver, down_pose

APPROACH = 0.08  # pre-grasp height above the grasp (m)
LIFT = 0.12  # lift above the grasp (m)
TILT = np.deg2rad(60)  # pour tilt about the gripper's closing axis (rad)
TIP_ABOVE_RIM = 0.1  # the spout's tip ends this far above the pot's rim (m)

ENV_ID = "WaterPlants-v1"


def _wrap_half_turn(a: float) -> float:
    return float((a + np.pi / 2) % np.pi - np.pi / 2)


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == 1:
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _pose(rot: np.ndarray, p) -> sapien.Pose:
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = p
    return sapien.Pose(m)


def solve(env, solver: Solver) -> None:
    e = env.unwrapped
    can = e.can.pose.sp
    x = can.to_transformation_matrix()[:3, 0]
    grasp_yaw = _wrap_half_turn(float(np.arctan2(x[1], x[0])))
    handle = e.handle_position()[0].cpu().numpy()
    grasp = down_pose(handle, grasp_yaw)
    solver.screw(down_pose(handle + [0, 0, APPROACH], grasp_yaw))
    solver.screw(grasp)
    solver.close_gripper()
    solver.screw(down_pose(handle + [0, 0, LIFT], grasp_yaw))

    # the can as held now, and where it must be for the spout's tip to hang over the pot
    can_in_tcp = e.agent.tcp.pose.sp.inv() * e.can.pose.sp
    pot = e.plant.pose.sp.p
    robot = e.agent.robot.pose.sp.p
    # pour sideways, across the line from the robot to the pot (the screw planner mostly
    # finds no path that tilts the hand toward or away from the robot); of the two sides,
    # the one that turns the can least
    radial = float(np.arctan2(pot[1] - robot[1], pot[0] - robot[0]))
    can_yaw = float(np.arctan2(x[1], x[0]))
    heading = min((radial + np.pi / 2, radial - np.pi / 2), key=lambda h: abs(np.angle(np.exp(1j * (h - can_yaw)))))
    tip_local = e.spout_tip_local.numpy()
    target_tip = np.array([pot[0], pot[1], e.pot_rim_height + TIP_ABOVE_RIM])
    rot = _rot(2, heading) @ _rot(1, TILT)
    pour = _pose(rot, target_tip - rot @ tip_local) * can_in_tcp.inv()
    # the same TCP point with the can still upright
    level = sapien.Pose(pour.p, (_pose(_rot(2, heading), [0, 0, 0]) * can_in_tcp.inv()).q)
    solver.screw(level)
    solver.screw(pour)
