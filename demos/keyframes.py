"""Keyframe discovery and keyframe labels for recorded demonstrations.

Two sources of keyframes, which must agree:

- the planner log (``keyframes.json`` beside the trajectories, written by
  ``demos.generate``): the exact target of every planner call. Datasets use these.
- the heuristic of the paper and PerAct (``heuristic_keyframes``): a step is a
  keyframe when the gripper's open state changes, or when the arm has stopped (every
  arm joint velocity below 0.1 rad/s, the gripper state unchanged over the steps
  around it, still for ``STILL_STEPS`` states, at most once per ``STOP_BUFFER`` steps)
  after moving (some joint was faster than that since the last keyframe, so a robot at
  rest, accelerating from rest, or settling in place adds none), and the last step is one.
  Tests check that these fall on the logged targets.

Step indexing follows ManiSkill's trajectories: ``env_states`` has ``T + 1`` entries
(state 0 after reset), ``actions`` has ``T``; state ``t`` is reached by actions
``0 .. t-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maniskill_tasks.base import ROBOT_UID

ARM_DOF = 7
"""Panda arm joints; the two finger joints follow them in qpos and qvel."""
ROOT_STATE_DIM = 13
"""An articulation state starts with the root pose (7) and root velocity (6)."""
GRIPPER_ACTION_INDEX = -1
"""pd_joint_pos actions end with the gripper command (+1 open, -1 closed)."""
STOP_VELOCITY = 0.1
"""rad/s: every arm joint slower than this counts as stopped"""
STOP_BUFFER = 4
"""after a stop keyframe, this many steps pass before another stop can count"""
STILL_STEPS = 2
"""a stop needs the arm still for this many consecutive states"""


@dataclass(frozen=True)
class TrajectoryArrays:
    """What keyframe discovery needs from one recorded episode."""

    qpos: np.ndarray
    """(T + 1, 9) robot joint positions per state"""
    qvel: np.ndarray
    """(T + 1, 9) robot joint velocities per state"""
    gripper_open: np.ndarray
    """(T + 1,) bool: the gripper command in force at each state (open at reset)"""


def trajectory_arrays(traj) -> TrajectoryArrays:
    """Read one ``traj_<i>`` group of a ManiSkill trajectory file (h5py group or dict)."""
    state = np.asarray(traj["env_states"]["articulations"][ROBOT_UID])
    dof = (state.shape[1] - ROOT_STATE_DIM) // 2
    qpos = state[:, ROOT_STATE_DIM : ROOT_STATE_DIM + dof]
    qvel = state[:, ROOT_STATE_DIM + dof : ROOT_STATE_DIM + 2 * dof]
    actions = np.asarray(traj["actions"])
    cmd = actions[:, GRIPPER_ACTION_INDEX] > 0
    gripper_open = np.concatenate([[True], cmd])
    return TrajectoryArrays(qpos=qpos, qvel=qvel, gripper_open=gripper_open)


def heuristic_keyframes(
    arr: TrajectoryArrays,
    stop_velocity: float = STOP_VELOCITY,
    buffer: int = STOP_BUFFER,
    still_steps: int = STILL_STEPS,
) -> list[int]:
    """State indices that the gripper-change / arm-stopped heuristic marks as keyframes."""
    n = len(arr.gripper_open)
    g = arr.gripper_open
    still = np.all(np.abs(arr.qvel[:, :ARM_DOF]) < stop_velocity, axis=1)
    keys: list[int] = []
    cooldown = 0
    anchor = 0  # state of the last keyframe (or the start)
    for i in range(1, n):
        last = i == n - 1
        gripper_changed = g[i] != g[i - 1]
        steady_gripper = i >= 2 and i + 1 < n and g[i - 2] == g[i - 1] == g[i] == g[i + 1]
        moved = not still[anchor + 1 : i].all()
        settled = i + 1 >= still_steps and still[i + 1 - still_steps : i + 1].all()
        stopped = cooldown <= 0 and settled and steady_gripper and moved and i < n - 2
        cooldown = buffer if stopped else cooldown - 1
        if gripper_changed or stopped or last:
            keys.append(i)
            anchor = i
    # a stop right before the final state duplicates it
    if len(keys) > 1 and keys[-1] - keys[-2] == 1:
        keys.pop(-2)
    return keys


def sample_steps(keyframe_steps: list[int], every_n: int = 10) -> list[int]:
    """Steps rendered into a dataset: 0, every keyframe step except the last, and every
    ``every_n``-th step between them (the paper's demo augmentation). ``every_n = 0`` keeps
    only the decision states (step 0 and the keyframes): the arm at rest, as evaluation sees it."""
    if every_n < 0:
        raise ValueError(f"every_n={every_n}: must be >= 0")
    last = keyframe_steps[-1]
    between = set(range(0, last, every_n)) if every_n else set()
    steps = between | {0} | {k for k in keyframe_steps if k < last}
    return sorted(steps)


def next_keyframe(keyframe_steps: list[int], step: int) -> int:
    """Index (into ``keyframe_steps``) of the first keyframe strictly after ``step``."""
    for i, k in enumerate(keyframe_steps):
        if k > step:
            return i
    raise ValueError(f"no keyframe after step {step} (keyframes at {keyframe_steps})")


def tcp_poses(env, states: list[dict], steps: list[int]) -> np.ndarray:
    """``(len(steps), 7)`` TCP poses (xyz + wxyz) at the given states, by setting each state."""
    base = env.unwrapped
    out = []
    for t in steps:
        base.set_state_dict(states[t])
        out.append(base.agent.tcp.pose.raw_pose[0].cpu().numpy())
    return np.stack(out)


def match_keyframes(
    tcp: np.ndarray, targets: list[dict], pos_tol: float = 0.01, rot_tol_deg: float = 5.0
) -> list[int | None]:
    """For each TCP pose ``(K, 7)``, the index of a logged target within ``pos_tol`` m and
    ``rot_tol_deg`` degrees, or None."""
    out: list[int | None] = []
    for pose in tcp:
        found = None
        for j, tgt in enumerate(targets):
            dp = np.linalg.norm(pose[:3] - np.asarray(tgt["pos"]))
            dq = abs(float(np.dot(pose[3:], np.asarray(tgt["quat"]))))
            ang = np.degrees(2 * np.arccos(min(1.0, dq)))
            if dp <= pos_tol and ang <= rot_tol_deg:
                found = j
                break
        out.append(found)
    return out
