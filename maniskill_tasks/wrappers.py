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
    """

    def __init__(self, env):
        self.env = env
        self.base = env.unwrapped
        self.visual_mode = self.base._obs_mode
        if self.visual_mode in NON_VISUAL_MODES:
            raise ValueError(f"obs_mode={self.visual_mode!r} renders nothing; make the env with e.g. 'rgb+depth'")

    def _blind(self, fn, *args, **kwargs):
        self.base._obs_mode = "none"
        try:
            return fn(*args, **kwargs)
        finally:
            self.base._obs_mode = self.visual_mode

    def reset(self, *args, **kwargs):
        return self._blind(self.env.reset, *args, **kwargs)

    def step(self, action):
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
