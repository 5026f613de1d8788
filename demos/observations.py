"""Turn ManiSkill observations into the arrays datasets and policies use (``sgr.keys``' layout).

The joint between the ManiSkill side (``maniskill_tasks``) and the policy library
(``sgr``): shared by the dataset builder (``demos.build_dataset``) and closed-loop
evaluation (``eval.rollout``), so a policy sees exactly what it was trained on.
"""

from __future__ import annotations

import numpy as np

from sgr import keys

DEPTH_SCALE = 1000.0
"""ManiSkill returns depth as int16 millimetres; datasets store float32 metres."""
FINGER_JOINTS = slice(7, 9)
"""qpos indices of the Panda's two finger joints."""


def camera_arrays(obs: dict, cameras, env_index: int = 0) -> dict[str, dict[str, np.ndarray]]:
    """``{camera: {rgb (H, W, 3) uint8, depth (H, W) float32 m, intrinsic_cv (3, 3), extrinsic_cv (3, 4)}}``
    for parallel env ``env_index`` of an ``rgb+depth`` observation."""
    out = {}
    for cam in cameras:
        if cam not in obs["sensor_data"]:
            raise KeyError(f"camera {cam!r} not in the observation (has {sorted(obs['sensor_data'])})")
        data, param = obs["sensor_data"][cam], obs["sensor_param"][cam]
        out[cam] = {
            keys.RGB: data["rgb"][env_index].cpu().numpy().astype(np.uint8),
            keys.DEPTH: data["depth"][env_index, ..., 0].cpu().numpy().astype(np.float32) / DEPTH_SCALE,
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
