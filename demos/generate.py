"""Generate motion-planned demonstrations of a task.

    python -m demos.generate --task ReachShape --num 100 --seed-start 0 --max-attempts 200 \
        --out demos_out [--workers 2] [--split seen] [--overwrite]

Tries seeds from ``--seed-start`` upward until ``--num`` successes or ``--max-attempts``
attempts. Successes only are recorded, state-only (``obs_mode="none"``), with ManiSkill's
``RecordEpisode`` under ``OUT/<env_id>/``:

- ``trajectories.h5`` / ``trajectories.json``: ManiSkill's trajectory format, replayable by
  ``mani_skill.trajectory.replay_trajectory`` (``python -m demos.replay`` registers the tasks first);
- ``keyframes.json``: per episode seed, the exact target of every planner call
  (``maniskill_tasks.planner.Keyframe``);
- ``summary.json``: ``env_id``, ``split``, ``attempted``, ``succeeded``, ``seeds``, ``failed_seeds``
  (with reasons), ``seconds``, ``demos_per_minute``.

The directory is written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from sgr.threads import limit_blas, limit_threads, threads_per_worker

TRAJ_NAME = "trajectories"


@dataclass(frozen=True)
class GenerateConfig:
    env_id: str
    num: int
    seed_start: int = 0
    max_attempts: int | None = None
    """defaults to 2 x num"""
    workers: int = 1
    split: str = "seen"

    def __post_init__(self):
        if self.num < 1:
            raise ValueError(f"--num {self.num}: must be >= 1")
        if self.seed_start < 0:
            raise ValueError(f"--seed-start {self.seed_start}: must be >= 0")
        if self.attempts < self.num:
            raise ValueError(f"--max-attempts {self.max_attempts}: must be >= --num {self.num}")
        if self.workers < 1:
            raise ValueError(f"--workers {self.workers}: must be >= 1")

    @property
    def attempts(self) -> int:
        return self.max_attempts if self.max_attempts is not None else 2 * self.num


def make_env(env_id: str, split: str, record_dir: str | None = None, name: str = TRAJ_NAME):
    """State-only env driven by the planner (``pd_joint_pos``), optionally recording."""
    import gymnasium as gym

    import maniskill_tasks  # noqa: F401  (registers the tasks)

    env = gym.make(env_id, obs_mode="none", control_mode="pd_joint_pos", render_mode=None, split=split)
    if record_dir is not None:
        from mani_skill.utils.wrappers.record import RecordEpisode

        env = RecordEpisode(
            env,
            output_dir=record_dir,
            trajectory_name=name,
            save_video=False,
            save_on_reset=False,
            record_reward=False,
            source_type="motionplanning",
            source_desc="sgr-maniskill demos.solutions (mplib screw + RRTConnect)",
        )
    return env


def _process_worker(threads: int, *args) -> None:
    """``_worker`` in a process of its own, with ``threads`` threads per thread pool."""
    limit_threads(threads)
    _worker(*args)


def _worker(cfg: GenerateConfig, part_dir: str, name: str, counters, lock, events) -> None:
    """Claim seeds from the shared counter, solve, keep successes until ``cfg.num`` are kept."""
    from demos.solutions import SOLUTIONS
    from maniskill_tasks.planner import PlanningFailed, Solver

    env = make_env(cfg.env_id, cfg.split, part_dir, name)
    env.reset(seed=cfg.seed_start)
    solver = Solver(env)
    solve = SOLUTIONS[cfg.env_id]
    keyframes: dict[str, list] = {}
    try:
        while True:
            with lock:
                if counters[0] >= cfg.attempts or counters[1] >= cfg.num:
                    break
                seed = cfg.seed_start + counters[0]
                counters[0] += 1
            env.reset(seed=seed)
            solver.begin()
            reason = None
            try:
                solve(env, solver)
                if not solver.success():
                    reason = "not solved"
            except PlanningFailed as e:
                reason = str(e)
            keep = False
            if reason is None:
                with lock:
                    if counters[1] < cfg.num:
                        counters[1] += 1
                        keep = True
            env.flush_trajectory(save=keep)
            if keep:
                keyframes[str(seed)] = solver.keyframe_dicts()
            events.put((seed, keep, reason))
    finally:
        env.close()
        with open(os.path.join(part_dir, f"{name}.keyframes.json"), "w") as f:
            json.dump(keyframes, f)


class _NoLock:
    """Stand-in for the shared lock when everything runs in this process (``--workers 1``)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class _Callback:
    """Stand-in for the event queue in this process: ``put`` calls ``fn``."""

    def __init__(self, fn):
        self.put = fn


def generate(cfg: GenerateConfig, out: str | Path, overwrite: bool = False, progress: bool = True) -> dict:
    """Run the generation; returns the summary (also written to ``summary.json``)."""
    from demos.solutions import SOLUTIONS

    if cfg.env_id not in SOLUTIONS:
        raise ValueError(f"no motion-planning solution for {cfg.env_id}; solutions exist for {sorted(SOLUTIONS)}")
    final = Path(out) / cfg.env_id
    if final.exists():
        if not overwrite:
            raise FileExistsError(f"{final} exists; pass --overwrite to replace it")
        shutil.rmtree(final)
    tmp = Path(out) / f".{cfg.env_id}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()
    names = [f"part{w}" for w in range(cfg.workers)]
    bar = tqdm(total=cfg.num, desc=f"demos {cfg.env_id}", unit="demo", disable=not progress)
    events_seen: list = []

    def on_event(ev):
        events_seen.append(ev)
        if ev[1]:
            bar.update(1)
        bar.set_postfix(attempted=len(events_seen))

    try:
        if cfg.workers == 1:
            with limit_blas(1):
                _worker(cfg, str(tmp), names[0], [0, 0], _NoLock(), _Callback(on_event))
        else:
            ctx = mp.get_context("spawn")
            counters = ctx.Array("i", [0, 0])
            lock = ctx.Lock()
            queue = ctx.Queue()
            threads = threads_per_worker(cfg.workers)
            procs = [
                ctx.Process(target=_process_worker, args=(threads, cfg, str(tmp), n, counters, lock, queue))
                for n in names
            ]
            for p in procs:
                p.start()
            while any(p.is_alive() for p in procs) or not queue.empty():
                try:
                    on_event(queue.get(timeout=0.2))
                except Exception:  # queue.Empty
                    pass
            for p in procs:
                p.join()
                if p.exitcode != 0:
                    raise RuntimeError(f"a demo worker exited with code {p.exitcode}")
        bar.close()
        _merge(tmp, names)
        seconds = time.perf_counter() - t0
        kept = sorted(s for s, keep, _ in events_seen if keep)
        summary = dict(
            env_id=cfg.env_id,
            split=cfg.split,
            seed_start=cfg.seed_start,
            requested=cfg.num,
            attempted=len(events_seen),
            succeeded=len(kept),
            seeds=kept,
            failed_seeds={str(s): r for s, keep, r in sorted(events_seen) if not keep and r is not None},
            seconds=round(seconds, 2),
            demos_per_minute=round(60 * len(kept) / max(seconds, 1e-9), 1),
            workers=cfg.workers,
        )
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
        os.replace(tmp, final)
        return summary
    except BaseException:
        bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _merge(tmp: Path, names: list[str]) -> None:
    """Merge the workers' trajectory files and keyframe logs into ``trajectories.*`` / ``keyframes.json``."""
    from mani_skill.trajectory.merge_trajectory import merge_trajectories

    parts = [tmp / f"{n}.h5" for n in names if (tmp / f"{n}.h5").exists()]
    merge_trajectories(str(tmp / f"{TRAJ_NAME}.h5"), [str(p) for p in parts])
    keyframes = {}
    for n in names:
        kf = tmp / f"{n}.keyframes.json"
        if kf.exists():
            keyframes.update(json.loads(kf.read_text()))
            kf.unlink()
    for p in parts:
        p.unlink()
        p.with_suffix(".json").unlink()
    (tmp / "keyframes.json").write_text(json.dumps(dict(sorted(keyframes.items(), key=lambda kv: int(kv[0])))))


def main(argv=None) -> int:
    import maniskill_tasks

    parser = argparse.ArgumentParser(prog="python -m demos.generate", description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, help=f"one of {', '.join(t[:-3] for t in maniskill_tasks.TASKS)}")
    parser.add_argument("--num", type=int, default=10, help="successful demos to record")
    parser.add_argument("--seed-start", type=int, default=0)
    parser.add_argument("--max-attempts", type=int, default=None, help="seeds to try at most (default 2 x num)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--split", default="seen", choices=["seen", "unseen", "all"])
    parser.add_argument("--out", default="demos_out")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    try:
        env_id = maniskill_tasks.resolve_task(args.task)
        if args.split != "seen" and env_id not in maniskill_tasks.GENERALIZATION_TASKS:
            raise ValueError(
                f"--split {args.split}: {env_id} has no attribute splits (only the generalization tasks "
                f"{', '.join(t[:-3] for t in maniskill_tasks.GENERALIZATION_TASKS)} do); drop --split"
            )
        if Path(args.out).exists() and not Path(args.out).is_dir():
            raise ValueError(f"--out {args.out} is a file; pass a directory")
        cfg = GenerateConfig(env_id, args.num, args.seed_start, args.max_attempts, args.workers, args.split)
        summary = generate(cfg, args.out, overwrite=args.overwrite)
    except (ValueError, FileExistsError) as e:
        print(f"demos.generate: {e}", file=sys.stderr)
        return 2
    print(
        f"{summary['env_id']}: {summary['succeeded']}/{summary['attempted']} succeeded in {summary['seconds']} s "
        f"({summary['demos_per_minute']} demos/min, {cfg.workers} worker(s)) -> {Path(args.out) / cfg.env_id}"
    )
    return 0 if summary["succeeded"] == cfg.num else 1


if __name__ == "__main__":
    from sgr.interrupt import run_main

    sys.exit(run_main(main, "demos.generate"))
