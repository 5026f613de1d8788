"""Closed-loop rollouts: observe, predict a keyframe, let the motion planner reach it.

At each decision the policy sees the observation (its cameras, the proprioception, the
instruction), predicts a keyframe action, and the planner executes it: a screw move when
the action says ignore-collisions, RRTConnect otherwise, then the gripper opens or closes.
This repeats until success or the task's decision limit. A failed plan ends the episode
as a failure with the reason recorded; it never crashes the run. An episode lost to
something that is not the policy's doing (the simulator, the observation path, a crash in
the planner) is recorded as an ``error`` instead, so that no leaderboard counts it against
the policy. Each episode has a wall-clock limit (``EPISODE_SECONDS``) as a last guard.
Observations are rendered only at decision points (``RenderOnDemand``).
"""

from __future__ import annotations

import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from sgr.data import keys
from sgr.data.action import KeyframeAction
from sgr.data.observation import ObservationError

EPISODE_SECONDS = 600.0
"""wall-clock seconds one episode may run (about ten times the longest seen on a slow day);
past it the episode is a failure, ``time limit ...``"""


class EpisodeTimeLimit(Exception):
    """The episode ran past its wall-clock limit."""


@contextmanager
def _time_limit(seconds: float | None):
    """Raise :class:`EpisodeTimeLimit` in this thread after ``seconds`` (SIGALRM; the main thread
    only: elsewhere, and with ``None``, no limit)."""
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum, frame):
        raise EpisodeTimeLimit(f"ran past {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def action_vector(act: KeyframeAction) -> np.ndarray:
    """The wrapper's 9-vector ``xyz | wxyz | open | ignore-collisions`` of a keyframe action."""
    return np.concatenate(
        [
            np.asarray(act.pos, np.float64).reshape(3),
            np.asarray(act.quat, np.float64).reshape(4),
            [float(np.asarray(act.open)), float(np.asarray(act.ignore_collisions))],
        ]
    )


class Policy(Protocol):
    """What a rollout needs of a policy. ``reset(seed)``, when the policy has it, is called
    at the start of every episode (learned policies ignore the seed)."""

    def predict_action(self, obs: dict) -> KeyframeAction:
        """obs: one observation (see ``observation_dict``) -> the next keyframe (unbatched)."""


@dataclass
class EpisodeResult:
    episode_seed: int
    success: bool
    decisions: int
    failure_reason: str | None
    """why the policy failed (None on success, or where the episode ended in an ``error``)"""
    seconds: float
    """wall clock of the episode"""
    cpu_seconds: float
    """CPU time of the process during the episode, all its threads (torch, the renderer):
    ``cpu_seconds / seconds`` is the number of cores the episode kept busy"""
    error: str | None = None
    """an episode lost to something that is not the policy's doing (``'ObservationError at
    decision 2: ...'``): neither a success nor a failure; the protocol runs it again on resume"""
    actions: list = field(default_factory=list)
    """the keyframe of every decision made, ``[x, y, z, qw, qx, qy, qz, open, ignore_collisions]``
    (world metres; rounded to 0.1 mm; None for a non-finite number): what
    ``eval.protocol.records.failure_category`` compares with the oracle's keyframes of the same episode"""
    distractors: list | None = None
    """where the task's other objects are (``distractor_positions``, world metres, rounded to 0.1 mm),
    for tasks that have them: a keyframe there is a ``wrong object`` failure"""

    def to_dict(self) -> dict:
        return asdict(self)


def observation_dict(base_env, obs: dict, cameras, gripper_open: bool, decision: int) -> dict:
    """A policy observation in the dataset's layout, unbatched:
    ``obs/<camera>/{rgb, depth, intrinsic_cv, extrinsic_cv}``, ``proprio`` (4,), ``instruction``."""
    from demos.observations import camera_arrays, camera_far, proprio_vector

    cams = camera_arrays(obs, cameras, far=camera_far(base_env, cameras))
    out = {keys.obs_key(c, f): v for c, d in cams.items() for f, v in d.items()}
    qpos = base_env.agent.robot.get_qpos()[0].cpu().numpy()
    out[keys.PROPRIO] = proprio_vector(qpos, gripper_open, decision, base_env.MAX_DECISIONS)
    out[keys.INSTRUCTION] = base_env.instructions[0]
    out[keys.TARGET_ATTRIBUTE] = base_env.target_attributes[0]
    return out


class Evaluator:
    """One env + planner, reused across episodes.

    env_id, split, cameras, camera_size: the task and the observation the policy was trained on.
    max_decisions: override of the task's ``MAX_DECISIONS``.
    obstacles: what RRTConnect moves avoid, ``"robot"`` or ``"scene"`` (``KeyframeActionWrapper``).
    time_limit: wall-clock seconds an episode may run (``EPISODE_SECONDS``; None: no limit).
    """

    def __init__(
        self,
        env_id: str,
        split: str = "seen",
        cameras=None,
        camera_size: int = 128,
        max_decisions: int | None = None,
        video_dir: str | None = None,
        obstacles: str = "robot",
        time_limit: float | None = EPISODE_SECONDS,
    ):
        import gymnasium as gym

        import maniskill_tasks  # noqa: F401
        from maniskill_tasks.base import CAMERAS
        from maniskill_tasks.keyframe import KeyframeActionWrapper

        self.env_id, self.split, self.cameras = env_id, split, tuple(CAMERAS if cameras is None else cameras)
        env = gym.make(
            env_id,
            obs_mode="rgb+depth",
            control_mode="pd_joint_pos",
            split=split,
            cameras=self.cameras,
            camera_size=camera_size,
            render_mode="rgb_array" if video_dir else None,
        )
        if video_dir:
            from mani_skill.utils.wrappers.record import RecordEpisode

            env = RecordEpisode(
                env,
                output_dir=video_dir,
                save_trajectory=False,
                save_video=True,
                save_on_reset=False,
                video_fps=20,
            )
        self.recording = bool(video_dir)
        self.env = KeyframeActionWrapper(env, obstacles=obstacles)  # the planner's moves, blind; rendered per decision
        self.max_decisions = max_decisions or self.env.unwrapped.MAX_DECISIONS
        self.time_limit = time_limit

    def run(self, policy: Policy, seed: int, video_name: str | None = None) -> EpisodeResult:
        """One episode from ``seed``."""
        t0, c0 = time.perf_counter(), time.process_time()
        state = {"decisions": 0, "actions": []}
        reason = error = None
        success = False
        try:
            with _time_limit(self.time_limit):
                success, reason = self._episode(policy, seed, state)
        except EpisodeTimeLimit as e:
            reason = f"time limit at decision {state['decisions']}: {e}"
        except _NotThePolicys as e:
            cause = e.__cause__
            error = f"{type(cause).__name__} at decision {state['decisions']}: {cause}"
        if self.recording:
            self.env.env.flush_video(name=video_name or f"seed{seed}")
        return EpisodeResult(
            int(seed),
            bool(success),
            state["decisions"],
            reason,
            round(time.perf_counter() - t0, 3),
            round(time.process_time() - c0, 3),
            error,
            state["actions"],
            state.get("distractors"),
        )

    def _episode(self, policy: Policy, seed: int, state: dict) -> tuple[bool, str | None]:
        """The decision loop: ``(success, failure reason)``. What the env, the observation path
        or the planner raise comes out as :class:`_NotThePolicys`; the policy's own errors (a
        non-finite action, no plan) are its failure."""
        base = self.env.unwrapped
        with _ours():
            obs, _ = self.env.reset(seed=seed)
        if hasattr(policy, "reset"):
            policy.reset(seed)
        others = base.distractor_positions() if hasattr(base, "distractor_positions") else None
        if others is not None:
            state["distractors"] = [[round(float(v), 4) for v in p] for p in others[0].cpu().numpy()]
        for d in range(self.max_decisions):
            state["decisions"] = d + 1  # the decision being made, counted when it fails too
            with _ours():
                if d:  # rendered here, at a decision, so the state an episode ends in is not
                    obs = self.env.observe()
                o = observation_dict(base, obs, self.cameras, self.env.gripper_open, d)
            try:
                vec = action_vector(policy.predict_action(o))
            except ObservationError as e:  # what we observed breaks the policy's contract
                raise _NotThePolicys() from e
            except (ValueError, RuntimeError, FloatingPointError) as e:  # the policy's own failure (NaN)
                return False, f"{type(e).__name__} at decision {d + 1}: {e}"
            state["actions"].append([round(float(v), 4) if np.isfinite(v) else None for v in vec])  # JSON: no NaN
            with _ours():
                info = self.env.execute(vec)
            if info["plan_failed"] is not None:
                kind = info["plan_error"]
                if kind == "PlanningFailed":
                    return False, f"plan failed at decision {d + 1}: {info['plan_failed']}"
                return False, f"{kind} at decision {d + 1}: {info['plan_failed']}"
            if info["success"]:
                return True, None
        return False, f"no success within {self.max_decisions} decisions"

    def execute(self, act: KeyframeAction) -> dict:
        """Move to the action's pose (screw or RRTConnect), then set the gripper; the move's info."""
        return self.env.execute(action_vector(act))

    def close(self) -> None:
        self.env.close()


class _NotThePolicys(Exception):
    """Raised from an exception (its ``__cause__``) of the env, the observation path or the planner."""


@contextmanager
def _ours():
    """Whatever this block raises (but a time limit or Ctrl-C) is not the policy's failure."""
    try:
        yield
    except EpisodeTimeLimit:
        raise
    except Exception as e:
        raise _NotThePolicys() from e


class PlannerKeyframePolicy:
    """Replays the motion-planning solution's keyframes: the upper bound a perfect
    keyframe predictor reaches, and the rollout loop's own test.

    ``reset(seed)`` re-solves the task from the episode's seed in a private state-only
    env; decision i then returns the solution's i-th keyframe.
    """

    def __init__(self, env_id: str, split: str = "seen"):
        from demos.generate import make_env
        from demos.solutions import SOLUTIONS
        from maniskill_tasks.planner import Solver

        self.env = make_env(env_id, split)
        self.env.reset(seed=0)
        self.solver = Solver(self.env)
        self.solve = SOLUTIONS[env_id]
        self._plan: list = []
        self._decision = 0

    def reset(self, seed: int) -> None:
        from maniskill_tasks.planner import PlanningFailed

        self.env.reset(seed=seed)
        self.solver.begin()
        try:
            self.solve(self.env, self.solver)
        except PlanningFailed:
            pass
        self._plan = list(self.solver.keyframes)
        self._decision = 0

    def predict_action(self, obs: dict) -> KeyframeAction:
        if not self._plan:
            raise RuntimeError("the planner found no solution for this seed")
        k = self._plan[min(self._decision, len(self._plan) - 1)]
        self._decision += 1
        return KeyframeAction(
            np.asarray(k.pos, np.float32), np.asarray(k.quat, np.float32), k.gripper_open, k.ignore_collisions
        )

    def close(self) -> None:
        self.env.close()
