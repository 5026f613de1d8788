"""The protocol's presets, seed ranges and episode units."""

from __future__ import annotations

from dataclasses import dataclass, replace

DEMO_SEED_START = 0
SELECT_SEED_START = 1_000_000
"""episodes that choose checkpoints"""
FINAL_SEED_START = 2_000_000
"""episodes that score the chosen checkpoints (disjoint from the selection episodes)"""


SCENES = ("new", "demos")


@dataclass(frozen=True)
class ProtocolPreset:
    demos: int
    """demonstrations recorded for training"""
    train_preset: str
    """``sgr.train --preset`` (model and batch sizes)"""
    iters: int
    save_every: int
    last_k: int
    """checkpoints scored for selection (the last ones)"""
    select_episodes: int
    top_k: int
    final_episodes: int
    seeds: tuple[int, ...]
    every_n: int = 10
    """dataset sampling (``demos.build_dataset --every-n``): 10 = the paper's demo augmentation
    (mid-motion states too); 0 = only the decision states, the arm at rest as evaluation decides"""
    scenes: str = "new"
    """the episodes scored: ``new`` (selection and final seeds of their own, never demonstrated) or
    ``demos`` (the training demos' own scenes: a method's fit, not its generalization)"""
    yaw_deg: float | None = None
    """yaw augmentation, +- degrees (``sgr.train --yaw``); None = the trainer's choice (off for
    generalization tasks, 45 otherwise)"""
    color_drop: float | None = None
    """probability of a sample's colours all zeroed (``sgr.train --color-drop``); None = the
    trainer's choice (0.2 single-task, 0.4 multi-task, 0 for generalization tasks)"""
    loss_rot: float | None = None
    """weight of the rotation cross-entropy beside the translation's L1 x 300 (``sgr.train
    --loss-rot``); None = the trainer's (1, the papers')"""

    def __post_init__(self):
        if self.scenes not in SCENES:
            raise ValueError(f"scenes={self.scenes!r}: choose one of {SCENES}")
        if self.scenes == "demos" and max(self.select_episodes, self.final_episodes) > self.demos:
            raise ValueError(
                f"scenes='demos': select_episodes={self.select_episodes} and final_episodes={self.final_episodes} "
                f"must not exceed demos={self.demos}"
            )
        if self.every_n < 0:
            raise ValueError(f"every_n={self.every_n}: must be >= 0")
        if self.yaw_deg is not None and not 0 <= self.yaw_deg <= 180:
            raise ValueError(f"yaw_deg={self.yaw_deg}: must be in [0, 180]")
        if self.color_drop is not None and not 0 <= self.color_drop <= 1:
            raise ValueError(f"color_drop={self.color_drop}: must be in [0, 1]")
        if self.loss_rot is not None and not self.loss_rot >= 0:
            raise ValueError(f"loss_rot={self.loss_rot}: must be >= 0")
        for name in ("demos", "iters", "save_every", "last_k", "select_episodes", "top_k", "final_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}: must be >= 1")
        if self.top_k > self.last_k:
            raise ValueError(f"top_k={self.top_k} exceeds last_k={self.last_k}")
        if self.iters // self.save_every < self.last_k:
            raise ValueError(
                f"iters={self.iters} with save_every={self.save_every} gives fewer than last_k="
                f"{self.last_k} checkpoints"
            )
        if not self.seeds:
            raise ValueError("seeds: need at least one")


PRESETS = {
    # the paper: 100 demos, 40k iterations, a checkpoint every 1k, last 20 x 25 episodes, top 3 x 100, 3 seeds
    "paper": ProtocolPreset(
        demos=100,
        train_preset="paper",
        iters=40_000,
        save_every=1_000,
        last_k=20,
        select_episodes=25,
        top_k=3,
        final_episodes=100,
        seeds=(0, 1, 2),
    ),
    # make demo (SGRv2 and one baseline) within half an hour on 2 CPU cores; figures in docs/results.md.
    # Demos are cheap and rendered decision states are what evaluation sees, so: many demos, one
    # sample per decision (every_n=0), rather than the paper's mid-motion augmentation.
    "cpu": ProtocolPreset(
        demos=480,
        train_preset="cpu",
        iters=1000,
        save_every=250,
        last_k=2,
        select_episodes=8,
        top_k=1,
        final_episodes=24,
        seeds=(0,),
        every_n=0,
    ),
    # a method's fit (#30): 16 ReachTarget-sized demos, scored on those 16 training scenes, the last checkpoint
    "fit": ProtocolPreset(
        demos=16,
        train_preset="cpu",
        iters=1000,
        save_every=500,
        last_k=1,
        select_episodes=1,
        top_k=1,
        final_episodes=16,
        seeds=(0,),
        every_n=0,
        scenes="demos",
    ),
    # end to end in a few minutes, for tests
    "smoke": ProtocolPreset(
        demos=2,
        train_preset="smoke",
        iters=4,
        save_every=2,
        last_k=2,
        select_episodes=1,
        top_k=1,
        final_episodes=1,
        seeds=(0,),
    ),
}


HOUSEHOLD: dict[str, dict] = {"cpu": dict(demos=100, yaw_deg=0.0, color_drop=0.0)}
"""What a preset changes for household tasks (docs/results.md, "The household tasks"). ``cpu``:
100 demos, the paper's number (the 480 of the reaching tasks would take five times the rendering
and caching for datasets of several keyframes an episode), and no yaw augmentation or colour
drop: at 1,000 steps they moved two hard tasks by a few of 24 episodes either way
(PutBooksOnBookshelf 25.0% without, 8.3% with them in the default box; PhoneOnBase 0.0 and
8.3), while the fitted crop without them took OpenMicrowave from 62.5% to 95.8%."""


_CPU_ROTATION_BUDGET = dict(iters=3000, loss_rot=10.0, yaw_deg=45.0)
HOUSEHOLD_TASK: dict[str, dict[str, dict]] = {
    "cpu": {"PhoneOnBase-v1": _CPU_ROTATION_BUDGET, "PutBooksOnBookshelf-v1": _CPU_ROTATION_BUDGET},
}
"""What a preset changes further for one household task trained by itself (docs/results.md, "The
household tasks"). ``cpu``: PhoneOnBase's grasp yaw, which the rotation loss never learned at the
papers' weight (it sat at the yaw labels' marginal entropy at 1,000 and 3,000 steps: 0.0% and
12.5%), takes a rotation weight of 10 and 3,000 steps. At that budget both tasks learned their
training scenes' yaws and not the new scenes' (PutBooksOnBookshelf 16.7%, 33.3% with 200 demos;
PhoneOnBase's training rotation-bin accuracy 0.99 against 33.3% of 24 validation scenes); the
official yaw augmentation (+-45 degrees) keeps the loss from being met by remembering each
scene: PutBooksOnBookshelf 54.2%, PhoneOnBase 91.7% of the same 24 validation scenes
(1,500,000-023) and 7/8 selection episodes against 4/8, training seed 1 both."""


HOUSEHOLD_STEPS_PER_TASK: dict[str, int] = {"cpu": 500}
"""A multi-task agent of household tasks trains at least this many steps a task (``cpu``: 4,000
for the eight, which scored 66.7% on average; docs/results.md, "One agent for the eight")."""


def task_preset(name: str, env_ids: list[str]) -> ProtocolPreset:
    """Preset ``name`` for these tasks, with :data:`HOUSEHOLD`'s changes where every task is a household
    task, :data:`HOUSEHOLD_TASK`'s where it is one such task alone, and
    :data:`HOUSEHOLD_STEPS_PER_TASK` where they are several."""
    from maniskill_tasks import HOUSEHOLD_TASKS

    preset = PRESETS[name]
    if name in HOUSEHOLD and env_ids and all(e in HOUSEHOLD_TASKS for e in env_ids):
        preset = replace(preset, **HOUSEHOLD[name])
        if len(env_ids) == 1:
            preset = replace(preset, **HOUSEHOLD_TASK.get(name, {}).get(env_ids[0], {}))
        elif name in HOUSEHOLD_STEPS_PER_TASK:
            preset = replace(preset, iters=max(preset.iters, HOUSEHOLD_STEPS_PER_TASK[name] * len(env_ids)))
    return preset


PRESET_OVERRIDES = (
    "demos",
    "iters",
    "save_every",
    "last_k",
    "select_episodes",
    "top_k",
    "final_episodes",
    "every_n",
)
"""Preset fields the command line can override (``--iters 1000`` etc.)."""


@dataclass(frozen=True)
class Unit:
    """One evaluated episode."""

    method: str
    seed: int
    checkpoint: int
    split: str
    episode_seed: int
    phase: str  # "select" or "final"

    @property
    def key(self) -> tuple:
        return (self.method, self.seed, self.checkpoint, self.split, self.episode_seed, self.phase)
