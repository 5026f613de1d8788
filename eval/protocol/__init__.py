"""The paper's evaluation protocol, end to end, resumable, with a leaderboard.

    python -m eval.protocol --task ReachShape | --tasks household  [--methods sgrv2 pointnext-lfs] [--preset cpu]
        [--seeds 0 1 2] [--out runs/ReachShape] [--workers 2] [--executor local|ray]
        [--ray-address auto] [--videos 2] [--device auto]
        [--demos N] [--iters N] [--save-every N] [--last-k K] [--select-episodes E1] [--top-k K]
        [--final-episodes E2]    (override the preset's values)

For each method and training seed: train (checkpoints every ``save_every``); score the
last ``last_k`` checkpoints on ``select_episodes`` episodes each; take the best ``top_k``
and score them on ``final_episodes`` episodes each; the seed's result is their mean.
Across seeds: mean and standard deviation. Generalization tasks train on the seen split,
select checkpoints on seen episodes, and report seen and unseen success separately.

Missing demos and datasets are generated first (demo seeds from 0, evaluation seeds from
1,000,000 and 2,000,000: disjoint, and recorded in ``RUN/protocol.json``). Every evaluated
episode is appended to ``RUN/episodes.jsonl``; a rerun with the same ``--out`` skips
finished training and finished episodes. An episode recorded with an ``error`` (lost to the
simulator or the observation path, not the policy: ``eval.rollout``) is not finished: it
counts in no success rate, is counted apart (``errors``), and runs again on the next rerun.
Results: ``RUN/results.json``, ``RUN/leaderboard.md``, ``RUN/success.png``, ``RUN/checkpoints.png``.

Its parts: :mod:`~eval.protocol.presets` (presets, seed ranges, units),
:mod:`~eval.protocol.pipeline` (demos, dataset, training), :mod:`~eval.protocol.executor`
(where episodes run), :mod:`~eval.protocol.records` (``episodes.jsonl``, rates),
:mod:`~eval.protocol.run` (:class:`Protocol`), :mod:`~eval.protocol.multitask` (one agent for
several tasks, ``--tasks``) and :mod:`~eval.protocol.cli`.
"""

from eval.protocol.cli import cli, main
from eval.protocol.executor import Runner
from eval.protocol.pipeline import ORACLE, TrainingFailed, ensure_all_trained, ensure_dataset, ensure_trained, train_dir
from eval.protocol.presets import (
    DEMO_SEED_START,
    FINAL_SEED_START,
    PRESET_OVERRIDES,
    PRESETS,
    SELECT_SEED_START,
    ProtocolPreset,
    Unit,
)
from eval.protocol.records import latest_episodes, load_episodes
from eval.protocol.run import Protocol, ProtocolMismatch, check_train_options

__all__ = [
    "DEMO_SEED_START",
    "FINAL_SEED_START",
    "ORACLE",
    "PRESET_OVERRIDES",
    "PRESETS",
    "SELECT_SEED_START",
    "Protocol",
    "ProtocolMismatch",
    "ProtocolPreset",
    "Runner",
    "TrainingFailed",
    "Unit",
    "check_train_options",
    "cli",
    "ensure_all_trained",
    "ensure_dataset",
    "ensure_trained",
    "latest_episodes",
    "load_episodes",
    "main",
    "train_dir",
]
