"""Turn ManiSkill observations into the arrays datasets and policies use (``sgr.data.keys``' layout).

The joint between the ManiSkill side (``maniskill_tasks``) and the policy library
(``sgr``): shared by the dataset builder (``demos.build_dataset``) and closed-loop
evaluation (``eval.rollout``), so a policy sees exactly what it was trained on.
"""

from __future__ import annotations

import numpy as np

from sgr.data import keys

DEPTH_SCALE = 1000.0
"""ManiSkill returns depth as int16 millimetres; datasets store float32 metres."""
DEPTH_SATURATED = np.iinfo(np.int16).max
"""int16 millimetres: the largest depth ManiSkill can write (32.767 m); a value at it is clipped, not measured"""
FINGER_JOINTS = slice(7, 9)
"""qpos indices of the Panda's two finger joints."""


def depth_metres(raw: np.ndarray, far: float | None = None) -> np.ndarray:
    """ManiSkill's depth ``(H, W)`` (int16 millimetres, or float metres) -> float32 metres, 0 = no return.

    ManiSkill casts ``-z * 1000`` to int16, so a surface past 32.767 m wraps to a negative value
    or to the int16 extremes: every value <= 0, the saturated 32767, a non-finite value and
    anything past the camera's ``far`` plane (metres) is a view of nothing, not a surface, and
    drops out of the point cloud (``sgr.data.observation``'s "0 = no return")."""
    raw = np.asarray(raw)
    if np.issubdtype(raw.dtype, np.integer):
        d = raw.astype(np.float32) / np.float32(DEPTH_SCALE)
        d[raw >= DEPTH_SATURATED] = 0.0
    else:
        d = raw.astype(np.float32)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    if far is not None:
        d[d > far] = 0.0
    return d


def camera_far(base_env, cameras) -> dict[str, float]:
    """``{camera: far plane (m)}`` of the env's cameras (``CameraConfig.far``)."""
    return {cam: float(base_env._sensors[cam].config.far) for cam in cameras if cam in base_env._sensors}


def camera_arrays(
    obs: dict, cameras, env_index: int = 0, far: dict[str, float] | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """``{camera: {rgb (H, W, 3) uint8, depth (H, W) float32 m, intrinsic_cv (3, 3), extrinsic_cv (3, 4)}}``
    for parallel env ``env_index`` of an ``rgb+depth`` observation. Depth through :func:`depth_metres`,
    cut at each camera's far plane where ``far`` (:func:`camera_far`) names it."""
    out = {}
    far = far or {}
    for cam in cameras:
        if cam not in obs["sensor_data"]:
            raise KeyError(f"camera {cam!r} not in the observation (has {sorted(obs['sensor_data'])})")
        data, param = obs["sensor_data"][cam], obs["sensor_param"][cam]
        out[cam] = {
            keys.RGB: data["rgb"][env_index].cpu().numpy().astype(np.uint8),
            keys.DEPTH: depth_metres(data["depth"][env_index, ..., 0].cpu().numpy(), far.get(cam)),
            keys.INTRINSIC: param["intrinsic_cv"][env_index].cpu().numpy().astype(np.float32),
            keys.EXTRINSIC: param["extrinsic_cv"][env_index].cpu().numpy().astype(np.float32),
        }
    return out


def proprio_vector(qpos: np.ndarray, gripper_open: bool, decision: int, max_decisions: int) -> np.ndarray:
    """The paper's four proprioceptive scalars ``(4,)``: gripper open, both finger joint
    positions, and the PerAct-style timestep of decision ``decision`` (clamped to the limit)."""
    out = np.zeros(keys.PROPRIO_DIM, dtype=np.float32)
    out[keys.PROPRIO_GRIPPER_OPEN] = float(gripper_open)
    out[keys.PROPRIO_LEFT_FINGER] = float(qpos[FINGER_JOINTS.start])
    out[keys.PROPRIO_RIGHT_FINGER] = float(qpos[FINGER_JOINTS.start + 1])
    out[keys.PROPRIO_TIMESTEP] = keys.normalized_timestep(min(decision, max_decisions - 1), max_decisions)
    return out
