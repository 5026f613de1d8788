"""Environment wrappers of the ManiSkill side."""

from __future__ import annotations

NON_VISUAL_MODES = ("none", "state", "state_dict")
"""observation modes that render no sensor"""


class RenderOnDemand:
    """Wrap a visual-``obs_mode`` env so that ``reset``/``step`` never render and
    ``observe()`` renders the current state once.

    ManiSkill renders every sensor at every ``step()`` of an env made with a visual
    ``obs_mode`` (about 80 ms a camera here); a motion planner takes tens of steps per
    keyframe, of which only the last is observed. The sensors exist whatever the mode,
    so the wrapper switches the env's observation mode to ``"none"`` while stepping.
    ``reset`` and ``step`` return an empty observation dict.

    A blind ``step`` also skips what nobody reads of it: ManiSkill's ``step`` evaluates the task
    and computes its reward after every control step (``get_info``, ``get_reward``; about 0.5 ms
    each, 50-odd steps a keyframe), and a planner's move reads neither (the keyframe wrapper
    evaluates once, after the move). Where ``env`` is the task under ManiSkill's time limit and
    gymnasium's order check only (no recorder, which writes every step) and the task keeps
    ``BaseEnv.step``, ``step`` runs the control step and counts it (``_step_action``,
    ``elapsed_steps``): the same physics, and ``step`` returns reward 0.0, not terminated and an
    empty ``info``. ``fast_steps=False`` keeps ManiSkill's whole ``step``.
    """

    def __init__(self, env, fast_steps: bool = True):
        self.env = env
        self.base = env.unwrapped
        self.visual_mode = self.base._obs_mode
        if self.visual_mode in NON_VISUAL_MODES:
            raise ValueError(f"obs_mode={self.visual_mode!r} renders nothing; make the env with e.g. 'rgb+depth'")
        self.fast_steps = fast_steps and _passive_wrappers(env) and _plain_step(self.base)

    def _blind(self, fn, *args, **kwargs):
        self.base._obs_mode = "none"
        try:
            return fn(*args, **kwargs)
        finally:
            self.base._obs_mode = self.visual_mode

    def reset(self, *args, **kwargs):
        return self._blind(self.env.reset, *args, **kwargs)

    def step(self, action):
        if self.fast_steps:
            self.base._step_action(action)
            self.base._elapsed_steps += 1
            return {}, 0.0, False, False, {}
        return self._blind(self.env.step, action)

    def observe(self) -> dict:
        """The full observation of the current state (renders every sensor once)."""
        return self.base.get_obs()

    @property
    def unwrapped(self):
        return self.base

    def __getattr__(self, name):
        return getattr(self.env, name)

    def close(self):
        self.env.close()


PASSIVE_WRAPPERS = ("TimeLimitWrapper", "OrderEnforcing", "PassiveEnvChecker")
"""wrappers (ManiSkill's time limit, gymnasium's checks) whose ``step`` only passes the step on and
reads the base env's counters: a blind step may go round them"""


def _passive_wrappers(env) -> bool:
    """Whether every wrapper between ``env`` and its base env is one of ``PASSIVE_WRAPPERS``."""
    while env is not env.unwrapped:
        if type(env).__name__ not in PASSIVE_WRAPPERS:
            return False
        env = env.env
    return True


def _plain_step(base) -> bool:
    """Whether ``base`` steps as ManiSkill's ``BaseEnv.step`` does (a task that overrides ``step``
    may do more in it than the control step: it keeps its whole step)."""
    from mani_skill.envs.sapien_env import BaseEnv

    return type(base).step is BaseEnv.step
