"""Colours and shapes of the generalization tasks, with their seen/unseen splits.

Colours are RLBench's 20 (``rlbench/const.py``), in RLBench's order: the first 10 are
seen in training, the last 10 unseen. Shapes: cube, cylinder and triangular prism are
seen; star and moon unseen.
"""

from __future__ import annotations

import numpy as np

COLORS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("red", (1.0, 0.0, 0.0)),
    ("maroon", (0.5, 0.0, 0.0)),
    ("lime", (0.0, 1.0, 0.0)),
    ("green", (0.0, 0.5, 0.0)),
    ("blue", (0.0, 0.0, 1.0)),
    ("navy", (0.0, 0.0, 0.5)),
    ("yellow", (1.0, 1.0, 0.0)),
    ("cyan", (0.0, 1.0, 1.0)),
    ("magenta", (1.0, 0.0, 1.0)),
    ("silver", (0.75, 0.75, 0.75)),
    ("gray", (0.5, 0.5, 0.5)),
    ("orange", (1.0, 0.5, 0.0)),
    ("olive", (0.5, 0.5, 0.0)),
    ("purple", (0.5, 0.0, 0.5)),
    ("teal", (0.0, 0.5, 0.5)),
    ("azure", (0.0, 0.5, 1.0)),
    ("violet", (0.5, 0.0, 1.0)),
    ("rose", (1.0, 0.0, 0.5)),
    ("black", (0.0, 0.0, 0.0)),
    ("white", (1.0, 1.0, 1.0)),
)
COLOR_NAMES = tuple(n for n, _ in COLORS)
COLOR_RGB = dict(COLORS)
SEEN_COLORS = COLOR_NAMES[:10]
UNSEEN_COLORS = COLOR_NAMES[10:]

SHAPES = ("cube", "cylinder", "triangular prism", "star", "moon")
SEEN_SHAPES = SHAPES[:3]
UNSEEN_SHAPES = SHAPES[3:]

SPLITS = ("seen", "unseen", "all")


def split_names(names: tuple[str, ...], seen: tuple[str, ...], split: str) -> tuple[str, ...]:
    """The target attributes a split draws from: ``seen``, the others, or all."""
    if split == "seen":
        return seen
    if split == "unseen":
        return tuple(n for n in names if n not in seen)
    if split == "all":
        return names
    raise ValueError(f"split={split!r}: choose one of {SPLITS}")


def sample_colors(rng: np.random.RandomState, k: int, split: str) -> list[str]:
    """``k`` distinct colour names; the first is the target.

    seen: all ``k`` from the seen colours; unseen: the target from the unseen colours,
    the distractors from all 20; all: all ``k`` from the 20.
    """
    targets = split_names(COLOR_NAMES, SEEN_COLORS, split)
    target = targets[rng.randint(len(targets))]
    pool = SEEN_COLORS if split == "seen" else COLOR_NAMES
    others = [c for c in pool if c != target]
    picks = rng.choice(len(others), size=k - 1, replace=False)
    return [target] + [others[i] for i in picks]
