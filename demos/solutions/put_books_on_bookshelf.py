"""PutBooksOnBookshelf-v1: pick the book nearest the bookshelf across its width, lay it flat on the top shelf.

Keyframes: above the book (screw); down to the grasp (screw); close; straight up above
the bookshelf's panels (screw); over the top shelf with the book turned along it
(screw); down until the book is just above the shelf (screw); open; up clear (screw).
"""

import numpy as np
import sapien

from maniskill_tasks.planner import Solver, down_pose

GRASP_ABOVE_CENTRE = 0.003  # TCP above the book's centre: the fingertips stay off the table
APPROACH = 0.08  # pre-grasp height above the grasp (m)
PANEL_CLEARANCE = 0.06  # the book's bottom passes this far above the bookshelf's panels (m)
DROP = 0.005  # the book is released this far above the top shelf (m)

ENV_ID = "PutBooksOnBookshelf-v1"


def _yaw(pose: sapien.Pose) -> float:
    x = pose.to_transformation_matrix()[:3, 0]
    return float(np.arctan2(x[1], x[0]))


def _wrap_half_turn(a: float) -> float:
    return float((a + np.pi / 2) % np.pi - np.pi / 2)


def _down_yaw(pose: sapien.Pose) -> float:
    """The ``yaw`` of ``down_pose`` that gives ``pose``'s closing (y) axis, in (-pi, pi]."""
    y = pose.to_transformation_matrix()[:3, 1]
    return float(np.arctan2(y[0], -y[1]))


def _yaw_quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def solve(env, solver: Solver) -> None:
    e = env.unwrapped
    c = e.cfg
    shelf = e.top_shelf_centre()[0].cpu().numpy()
    book = min(e.books, key=lambda b: float(np.linalg.norm(b.pose.sp.p[:2] - shelf[:2])))
    pose = book.pose.sp
    grasp_yaw = _wrap_half_turn(_yaw(pose))
    grasp = down_pose(pose.p + [0, 0, GRASP_ABOVE_CENTRE], grasp_yaw)
    carry_z = c.shelf_height + PANEL_CLEARANCE + c.book_half_size[2] + GRASP_ABOVE_CENTRE
    solver.screw(down_pose(grasp.p + [0, 0, APPROACH], grasp_yaw))
    solver.screw(grasp)
    solver.close_gripper()
    solver.screw(down_pose([*grasp.p[:2], carry_z], grasp_yaw))

    # where the TCP must be for the book (as it is held now) to lie on the top shelf,
    # its length along the shelf
    book_in_tcp = e.agent.tcp.pose.sp.inv() * book.pose.sp
    along = _yaw(e.shelf.pose.sp) + np.pi / 2
    goal_p = shelf + [0, 0, c.book_half_size[2] + DROP]
    candidates = [sapien.Pose(goal_p, _yaw_quat(along + turn)) * book_in_tcp.inv() for turn in (0.0, np.pi)]
    # keep the one with the wrist nearer its middle (the yaw of down_pose nearer 0)
    place = min(candidates, key=lambda t: abs(_down_yaw(t)))
    solver.screw(sapien.Pose([*place.p[:2], carry_z], place.q))
    solver.screw(place)
    solver.open_gripper()
    solver.screw(sapien.Pose([*place.p[:2], carry_z], place.q))
