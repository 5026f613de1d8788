"""Where episodes run: this process, a pool of worker processes, or Ray."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from eval.protocol.pipeline import ORACLE, train_dir
from eval.protocol.presets import Unit

_CACHE: dict = {}

PRECISION_ENV = "SGR_EVAL_PRECISION"
"""set (``fp32``, ``bf16``, ``fp16``) by ``eval.bench --precision``: the policies act in it instead of the
precision they trained in; the protocol never sets it"""


def _evaluate_unit(args) -> dict:
    """Run one episode (in a worker process; evaluators and policies are cached per process)."""
    unit, env_id, run, cameras, device, obstacles = args
    from eval.rollout import Evaluator
    from sgr.checkpoint import load_policy

    ev_key = ("ev", env_id, unit.split, obstacles)
    if ev_key not in _CACHE:
        _CACHE[ev_key] = Evaluator(env_id, split=unit.split, cameras=cameras, obstacles=obstacles)
    if unit.method == ORACLE:
        from eval.rollout import PlannerKeyframePolicy

        key = ("oracle", env_id, unit.split)
        if key not in _CACHE:
            _CACHE[key] = PlannerKeyframePolicy(env_id, split=unit.split)
        res = _CACHE[ev_key].run(_CACHE[key], unit.episode_seed)
        return {**asdict(unit), **res.to_dict()}
    import os

    precision = os.environ.get(PRECISION_ENV) or None
    pol_key = ("pol", unit.method, unit.seed, unit.checkpoint, precision)
    if pol_key not in _CACHE:
        for k in [k for k in _CACHE if k[0] == "pol"]:
            del _CACHE[k]  # keep one policy in memory
        from sgr.checkpoint import checkpoint_paths

        path = dict(checkpoint_paths(train_dir(Path(run), unit.method, unit.seed)))[unit.checkpoint]
        _CACHE[pol_key] = load_policy(path, device=device, precision=precision)
    res = _CACHE[ev_key].run(_CACHE[pol_key], unit.episode_seed)
    return {**asdict(unit), **res.to_dict()}


def _ray_evaluate(units, env_id, run, cameras, device, obstacles):
    return [_evaluate_unit((u, env_id, run, cameras, device, obstacles)) for u in units]


class Runner:
    """Runs units locally (in-process or a process pool) or on Ray; yields episode records.

    threads: threads per worker process. ``None`` (the protocol): one worker runs in this
    process with all its threads, several share the cores (``threads_per_worker``). A
    number runs every count, 1 included, in a pool with that many threads per worker
    (``eval.bench --threads 1``: how the pool scales when every worker has one core).
    """

    def __init__(self, executor: str, workers: int, ray_address: str | None, threads: int | None = None):
        if threads is not None and threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads!r}")
        self.executor, self.workers, self.ray_address, self.threads = executor, workers, ray_address, threads
        self._pool = None

    def map(self, units: list[Unit], env_id: str, run: Path, cameras, device: str, obstacles: str = "robot"):
        """obstacles: what the rollout's RRTConnect avoids (``KeyframeActionWrapper(obstacles=)``)."""
        args = [(u, env_id, str(run), tuple(cameras), device, obstacles) for u in units]
        if not args:
            return
        if self.executor == "ray":
            yield from self._ray(units, env_id, run, cameras, device, obstacles)
        elif self.workers <= 1 and self.threads is None:
            from sgr.utils.threads import limit_blas

            for a in args:
                with limit_blas(1):
                    rec = _evaluate_unit(a)
                yield rec
        else:
            if self._pool is None:  # kept from the selection phase to the final one
                from sgr.utils.workers import start_pool

                self._pool = start_pool(max(1, self.workers), self.threads)
            try:
                yield from self._pool.imap_unordered(_evaluate_unit, args)
            except BaseException:  # Ctrl-C, an error, or the caller stopped early: no one waits for the rest
                self.terminate()
                raise

    def _ray(self, units, env_id, run, cameras, device, obstacles):
        import ray

        if not ray.is_initialized():
            ray.init(
                address=self.ray_address,
                num_cpus=None if self.ray_address else max(self.workers, 1),
                include_dashboard=False,
                log_to_driver=False,
            )
        remote = ray.remote(num_cpus=1)(_ray_evaluate)
        n = max(self.workers, 1)
        chunks = [units[i::n] for i in range(n)]
        pending = [remote.remote(c, env_id, str(run), tuple(cameras), device, obstacles) for c in chunks if c]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for rec in ray.get(done[0]):
                yield rec

    def close(self):
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None

    def terminate(self):
        """Stop the worker processes now (their unfinished episodes are not recorded)."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None
