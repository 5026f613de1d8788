"""Where a run's time goes: named phases timed where they happen, summed where a command records them.

A command opens :func:`recording` around its work; code anywhere below it marks its parts with
:func:`phase` (``with phase("point cache"): ...``), and the recorder sums each name's seconds.
Phases nest: a phase's seconds exclude the phases inside it (training's exclude the caches it
builds first), so the recorded seconds add up to the recorded span. Without a recorder, a
:func:`phase` costs a clock read and records nothing.

    with recording() as rec:
        with phase("demos"):
            ...
    rec.seconds  # {"demos": 12.3, ...}
"""

from __future__ import annotations

import contextlib
import time
from typing import Iterator

_ACTIVE: list[Recorder] = []


class Recorder:
    """Seconds per phase name (exclusive of the phases nested inside), in the order first seen."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._stack: list[list] = []  # [name, start, seconds of the phases inside]

    def _enter(self, name: str) -> None:
        self._stack.append([name, time.perf_counter(), 0.0])

    def _exit(self) -> None:
        name, start, inner = self._stack.pop()
        spent = time.perf_counter() - start
        self.seconds[name] = self.seconds.get(name, 0.0) + spent - inner
        if self._stack:
            self._stack[-1][2] += spent


@contextlib.contextmanager
def recording() -> Iterator[Recorder]:
    """Record the :func:`phase` blocks run inside this block (the innermost recorder takes them)."""
    rec = Recorder()
    _ACTIVE.append(rec)
    try:
        yield rec
    finally:
        _ACTIVE.remove(rec)


@contextlib.contextmanager
def phase(name: str) -> Iterator[None]:
    """Time the block as ``name`` in the active recorder (nothing without one)."""
    rec = _ACTIVE[-1] if _ACTIVE else None
    if rec is None:
        yield
        return
    rec._enter(name)
    try:
        yield
    finally:
        rec._exit()


def merged(*parts: dict[str, float] | None) -> dict[str, float]:
    """Phase seconds summed name by name (an earlier invocation's beside this one's), rounded to 0.1 s."""
    out: dict[str, float] = {}
    for part in parts:
        for k, v in (part or {}).items():
            if isinstance(v, (int, float)):
                out[k] = out.get(k, 0.0) + float(v)
    return {k: round(v, 1) for k, v in out.items()}


def breakdown(seconds: dict[str, float], total: float) -> list[str]:
    """``name  seconds  share`` lines, largest first, with what no phase covered as ``other``."""
    rows = list(seconds.items())
    other = total - sum(seconds.values())
    if other > 0.05:
        rows.append(("other", other))
    rows.sort(key=lambda kv: -kv[1])
    width = max((len(k) for k, _ in rows), default=5)
    return [f"  {k:<{width}}  {v:9.1f} s  {100 * v / total if total > 0 else 0:5.1f}%" for k, v in rows]
