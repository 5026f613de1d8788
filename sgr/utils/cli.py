"""What every command shares: the one-line bad-input error and argparse types."""

from __future__ import annotations


class UserError(RuntimeError):
    """Bad input; reported as one line, exit status 2."""


def finite_float(text: str) -> float:
    """An argparse ``type``: a float that is finite (``inf`` and ``nan`` parse as floats)."""
    import math

    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


finite_float.__name__ = "finite number"  # argparse names the type in its message: "invalid finite number value"


def nonnegative_float(text: str) -> float:
    """An argparse ``type``: a finite float >= 0 (a loss weight), refused at parsing, before any work."""
    value = finite_float(text)
    if value < 0:
        raise ValueError(text)
    return value


nonnegative_float.__name__ = "non-negative number"  # "invalid non-negative number value: '-1'"


def positive_int(text: str) -> int:
    """An argparse ``type``: an integer >= 1 (a size), refused at parsing, before any work."""
    value = int(text)
    if value < 1:
        raise ValueError(text)
    return value


positive_int.__name__ = "positive integer"  # "invalid positive integer value: '0'"
