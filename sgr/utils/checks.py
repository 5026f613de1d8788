"""The checks configuration dataclasses run in ``__post_init__``: each raises ``ValueError`` quoting the value."""

from __future__ import annotations

from typing import Any


def check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def positive_int(name: str, value: Any) -> None:
    check(
        isinstance(value, int) and not isinstance(value, bool) and value > 0,
        f"{name} must be a positive integer, got {value!r}",
    )


def probability(name: str, value: Any) -> None:
    check(
        isinstance(value, (int, float)) and 0.0 <= float(value) <= 1.0,
        f"{name} must be a probability in [0, 1], got {value!r}",
    )
