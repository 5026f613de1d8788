"""Sharing the CPU cores between worker processes.

A process here runs three thread pools besides Python: torch's intra-op threads,
lavapipe's render threads (``LP_NUM_THREADS``, read when the renderer starts) and
numpy's OpenBLAS. The last one matters more than it looks: mplib's planner inverts a
4x4 pose with ``np.linalg.inv`` for every plan, OpenBLAS 0.3.23 runs even that on its
thread pool, and the pool's thread then spins while it waits for more: it used 15 % of
a core during evaluation. Two evaluation workers on two cores then ran four busy
threads, and each episode took 15 % longer than alone (measured: docs/notes/parallel-workers.md).
``limit_threads`` gives every pool of a worker the same share.
"""

from __future__ import annotations

import os

THREAD_ENV = ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""read by lavapipe, OpenMP, OpenBLAS and MKL when they start"""


def cpu_count() -> int:
    """Cores this process may run on (the affinity mask, which containers narrow)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def threads_per_worker(workers: int) -> int:
    """Each of ``workers`` processes gets ``cpu_count() // workers`` threads, at least 1."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    return max(1, cpu_count() // workers)


def limit_threads(n: int) -> None:
    """Run this process's thread pools with ``n`` threads each.

    Sets the environment variables of the libraries not started yet (``THREAD_ENV``),
    limits those already loaded (OpenBLAS, OpenMP) through threadpoolctl, and sets
    torch's intra-op threads. Meant as a worker pool's ``initializer``.
    """
    if n < 1:
        raise ValueError(f"threads must be >= 1, got {n!r}")
    for var in THREAD_ENV:
        os.environ[var] = str(n)
    from threadpoolctl import threadpool_limits

    threadpool_limits(n)
    import torch

    torch.set_num_threads(n)


def limit_blas(n: int = 1):
    """Context manager: numpy's BLAS with ``n`` threads inside it (torch keeps its own)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(n, user_api="blas")
