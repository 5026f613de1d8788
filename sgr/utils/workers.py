"""Worker processes, started in one place.

Every command that works in parallel (``demos.generate``, ``demos.build_dataset``,
``eval.protocol`` and ``eval.bench``) starts its workers here, so they all:

* use the ``spawn`` start method (SAPIEN's renderer, torch and lavapipe are not fork-safe);
* run each worker's thread pools with its share of the cores (:mod:`sgr.utils.threads`);
* start with SIGINT ignored, so that Ctrl-C reaches the parent only, which then stops them
  (:func:`pool` terminates its pool; :func:`stop_processes` forwards the signal to processes
  that answer it and terminates those that do not).

Ray (``eval.protocol --executor ray``) schedules its own workers; the protocol's runner
uses it in place of :func:`start_pool`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from contextlib import contextmanager
from multiprocessing.context import SpawnContext
from multiprocessing.pool import Pool
from typing import Any, Callable, Iterator, Sequence

from sgr.utils.interrupt import sigint_ignored
from sgr.utils.threads import limit_threads, threads_per_worker


def context() -> SpawnContext:
    """The start method of every worker (and of the queues, locks and arrays they share)."""
    return mp.get_context("spawn")


def start_pool(workers: int, threads: int | None = None) -> Pool:
    """A pool of ``workers`` processes with ``threads`` threads per thread pool each
    (default: ``threads_per_worker(workers)``). The caller closes or terminates it."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    n = threads_per_worker(workers) if threads is None else threads
    if n < 1:
        raise ValueError(f"threads must be >= 1, got {threads!r}")
    with sigint_ignored():
        return context().Pool(workers, initializer=limit_threads, initargs=(n,))


@contextmanager
def pool(workers: int, threads: int | None = None) -> Iterator[Pool]:
    """:func:`start_pool` as a context: closed and joined after the block, terminated at once
    if the block raises (Ctrl-C included), so no worker outlives an error."""
    p = start_pool(workers, threads)
    try:
        yield p
    except BaseException:
        p.terminate()
        p.join()
        raise
    p.close()
    p.join()


def _limited(threads: int, target: Callable[..., Any], args: tuple) -> None:
    limit_threads(threads)
    target(*args)


def start_processes(target: Callable[..., Any], args: Sequence[tuple], threads: int | None = None) -> list:
    """One started process per tuple of ``args``, each running ``target(*a)`` with ``threads``
    threads per thread pool (default: the cores shared among them). ``target`` starts with SIGINT
    ignored; one that should stop on Ctrl-C installs a handler (see :func:`stop_processes`)."""
    n = threads_per_worker(max(1, len(args))) if threads is None else threads
    ctx = context()
    procs = [ctx.Process(target=_limited, args=(n, target, tuple(a))) for a in args]
    with sigint_ignored():
        for p in procs:
            p.start()
    return procs


def stop_processes(procs: Sequence, grace_s: float = 60.0) -> None:
    """Forward SIGINT to the processes still running, wait up to ``grace_s`` for each, and kill
    (SIGKILL) those that have not stopped by then: a worker that answers SIGTERM itself
    (:func:`sgr.utils.interrupt.answer_stop_signals`) would not stop on ``terminate`` while stuck."""
    for p in procs:
        if p.is_alive():
            os.kill(p.pid, signal.SIGINT)
    with sigint_ignored():
        for p in procs:
            p.join(grace_s)
            if p.is_alive():
                p.kill()
                p.join()
