"""Seeded object placement helpers (numpy, one RNG per parallel env)."""

from __future__ import annotations

import numpy as np


def sample_separated(
    rng: np.random.RandomState, n: int, low, high, min_dist: float, max_tries: int = 1000
) -> np.ndarray:
    """``(n, D)`` points uniform in the box [low, high) with pairwise distance >= ``min_dist``.

    Rejection sampling, one point at a time; restarts when a point cannot be placed.
    Raises ``ValueError`` when the box cannot hold ``n`` points that far apart.
    """
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    for _ in range(max_tries):
        pts: list[np.ndarray] = []
        for _ in range(50 * n):
            p = rng.uniform(low, high)
            if all(np.linalg.norm(p - q) >= min_dist for q in pts):
                pts.append(p)
                if len(pts) == n:
                    return np.stack(pts)
    raise ValueError(f"cannot place {n} points {min_dist} m apart in [{low}, {high})")


def sample_separated_xy(rng, n: int, x_range, y_range, min_dist: float) -> np.ndarray:
    """``(n, 2)`` table positions at least ``min_dist`` apart."""
    return sample_separated(rng, n, (x_range[0], y_range[0]), (x_range[1], y_range[1]), min_dist)
