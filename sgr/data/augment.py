"""Training augmentation of points and action together: the rigid SE(3) perturbation."""

from __future__ import annotations

import math

import numpy as np

from sgr.data import action as act


def se3_perturbation(
    rng: np.random.Generator, translation: float, yaw_deg: float, yaw_step_deg: float = 0.0
) -> tuple[np.ndarray, float]:
    """Random (shift (3,), yaw radians): shift uniform in +-translation per axis, yaw uniform in
    +-yaw_deg, rounded to a multiple of ``yaw_step_deg`` when that is > 0 (official SGR: 5 degrees,
    the rotation bins' resolution, so the rotated label stays on the bin grid)."""
    shift = rng.uniform(-translation, translation, 3) if translation > 0 else np.zeros(3)
    yaw = float(rng.uniform(-yaw_deg, yaw_deg)) if yaw_deg > 0 else 0.0
    if yaw_step_deg > 0:
        yaw = round(yaw / yaw_step_deg) * yaw_step_deg
    return shift, math.radians(yaw)


def apply_se3(
    points: np.ndarray, pos: np.ndarray, quat: np.ndarray, shift: np.ndarray, yaw: float, centre: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotate by ``yaw`` about the vertical axis through ``centre``, then shift: points (N, 3), pos (3,), quat (4,)."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p2 = (points - centre) @ rot.T + centre + shift
    pos2 = (pos - centre) @ rot.T + centre + shift
    qz = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    quat2 = act.quat_normalize(act.quat_multiply(qz, np.asarray(quat, np.float64)))
    return p2.astype(np.float32), pos2.astype(np.float32), np.asarray(quat2, np.float32)
