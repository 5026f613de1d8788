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

The demos are recorded into ``OUT/.<env_id>.partial/`` and the directory is renamed to
``OUT/<env_id>`` when complete. A run stopped early (Ctrl-C: exit status 130) keeps its
finished demos there; the same command resumes it and records what one uninterrupted run
records; other settings on the same ``--out`` are refused (``--overwrite`` discards them). The
same command after a finished run does nothing and exits 0; a second generation of the task into
the same ``--out`` while one runs is refused (exit status 2): one process writes a task's demos.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from sgr.utils import workers as worker_procs
from sgr.utils.identity import differences
from sgr.utils.interrupt import command
from sgr.utils.threads import limit_blas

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


def _process_worker(*args) -> None:
    """``_worker`` in a process of its own (:func:`sgr.utils.workers.start_processes`: its thread share set,
    SIGINT ignored at start); answers SIGINT from the first seed on: Ctrl-C (or the parent, which
    forwards it) stops the worker after it has closed its files, the seed in progress dropped; so does
    SIGTERM."""
    from sgr.utils.interrupt import answer_stop_signals

    answer_stop_signals()
    try:
        _worker(*args)
    except KeyboardInterrupt:
        pass


def _worker(cfg: GenerateConfig, part_dir: str, name: str, todo: list[int], counters, lock, events) -> None:
    """Claim seeds of ``todo`` in order (``counters[0]`` indexes it), solve, keep successes while
    fewer than ``cfg.num`` are kept (``counters[1]``); stop early when ``counters[2]`` is set.

    Every finished seed is one line of ``<name>.attempts.jsonl`` (seed, kept, reason and, when
    kept, the planner's keyframes), written with the episode's trajectory in one step that
    Ctrl-C cannot split (:func:`sgr.utils.interrupt.deferred_sigint`): what the log says was kept is in
    ``<name>.h5``, so an interrupted generation resumes from it."""
    from demos.solutions import SOLUTIONS
    from maniskill_tasks.planner import PlanningFailed, Solver
    from sgr.utils.interrupt import deferred_sigint

    env = make_env(cfg.env_id, cfg.split, part_dir, name)
    log = open(os.path.join(part_dir, f"{name}{ATTEMPTS_SUFFIX}"), "a")
    try:
        env.reset(seed=cfg.seed_start)
        solver = Solver(env)
        solve = SOLUTIONS[cfg.env_id]
        while True:
            with lock:
                if counters[2] or counters[0] >= len(todo) or counters[1] >= cfg.num:
                    break
                seed = todo[counters[0]]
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
            with deferred_sigint():
                keep = False
                if reason is None:
                    with lock:
                        if counters[1] < cfg.num:
                            counters[1] += 1
                            keep = True
                env.flush_trajectory(save=keep)
                rec = {"seed": seed, "kept": keep, "reason": reason}
                if keep:
                    env._h5_file.flush()  # RecordEpisode writes the json on every flush; the h5 too now
                    rec["keyframes"] = solver.keyframe_dicts()
                log.write(json.dumps(rec) + "\n")
                log.flush()
            events.put((seed, keep, reason))
    finally:
        with deferred_sigint():
            log.close()
            env.close()


ATTEMPTS_SUFFIX = ".attempts.jsonl"
IDENTITY_FILE = "identity.json"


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


def partial_dir(out: str | Path, env_id: str) -> Path:
    """Where an unfinished generation of ``env_id`` lives (renamed to ``OUT/<env_id>`` when complete)."""
    return Path(out) / f".{env_id}.partial"


def generation_identity(cfg: GenerateConfig) -> dict:
    """The settings that decide which demos a generation records (``--workers`` does not)."""
    return dict(env_id=cfg.env_id, split=cfg.split, seed_start=cfg.seed_start, num=cfg.num, attempts=cfg.attempts)


def _read_attempts(path: Path) -> list[dict]:
    recs = []
    for line in path.read_text().splitlines():
        try:
            recs.append(json.loads(line))
        except ValueError:  # a line cut by a hard kill: the seed is tried again
            break
    return recs


def _finished_parts(tmp: Path) -> dict[str, list[dict]]:
    """The parts of earlier sessions whose records can be trusted: ``{name: attempt records}``.

    A part whose trajectory file does not read, or does not hold exactly the episodes its log
    kept (a worker killed hard), is deleted; its seeds are tried again."""
    import h5py

    parts = {}
    for log in sorted(tmp.glob(f"*{ATTEMPTS_SUFFIX}")):
        name = log.name[: -len(ATTEMPTS_SUFFIX)]
        recs = _read_attempts(log)
        kept = [r["seed"] for r in recs if r["kept"]]
        ok = True
        if kept:
            try:
                meta = json.loads((tmp / f"{name}.json").read_text())
                seeds = [ep["episode_seed"] for ep in meta["episodes"]]
                with h5py.File(tmp / f"{name}.h5", "r") as f:
                    ok = seeds == kept and all(f"traj_{ep['episode_id']}" in f for ep in meta["episodes"])
                    for ep in meta["episodes"]:
                        f[f"traj_{ep['episode_id']}"]["actions"][-1]
            except (OSError, ValueError, KeyError):
                ok = False
        if ok:
            parts[name] = recs
        else:
            for suffix in (ATTEMPTS_SUFFIX, ".h5", ".json"):
                (tmp / f"{name}{suffix}").unlink(missing_ok=True)
    for stray in tmp.glob("*.h5"):  # a session's file without a log: nothing it holds was logged
        if stray.name[: -len(".h5")] not in parts:
            stray.unlink()
            stray.with_suffix(".json").unlink(missing_ok=True)
    return parts


def lock_name(env_id: str) -> str:
    """The lock file under ``--out`` held by the one process generating ``env_id`` there (several tasks
    may share one ``--out``; each has its own writer)."""
    return f".{env_id}.lock"


class FinishedGeneration(dict):
    """The summary of a generation found finished under ``--out`` with the same settings: nothing was done."""


def generate(cfg: GenerateConfig, out: str | Path, overwrite: bool = False, progress: bool = True) -> dict:
    """Run the generation; returns the summary (also written to ``summary.json``).

    The process holds ``OUT/.<env_id>.lock`` (an OS lock, :func:`sgr.utils.paths.run_lock`) while it
    runs: a second generation of the task into the same ``--out`` meets
    :class:`sgr.utils.paths.RunInUse` before it touches anything. Demos are recorded into
    ``OUT/.<env_id>.partial/`` and kept there when the run stops early (Ctrl-C, an error): the same
    command then resumes, keeps the finished demos and tries the seeds not tried yet, in order, so it
    records what one uninterrupted run records. A finished generation with the same settings is
    returned as it is (a :class:`FinishedGeneration`, no work); other settings are refused, naming
    what differs (``overwrite`` discards the old demos)."""
    from demos.solutions import SOLUTIONS
    from sgr.utils.paths import run_lock

    if cfg.env_id not in SOLUTIONS:
        raise ValueError(f"no motion-planning solution for {cfg.env_id}; solutions exist for {sorted(SOLUTIONS)}")
    with run_lock(out, "--out", name=lock_name(cfg.env_id), what=f"generating {cfg.env_id}"):
        return _generate(cfg, Path(out), overwrite, progress)


def _generate(cfg: GenerateConfig, out: Path, overwrite: bool, progress: bool) -> dict:
    """:func:`generate` once this process holds the task's lock under ``out``."""
    final = out / cfg.env_id
    tmp = partial_dir(out, cfg.env_id)
    identity = generation_identity(cfg)
    if final.exists() and overwrite:
        shutil.rmtree(final)
    if final.exists():
        try:
            old = json.loads((final / IDENTITY_FILE).read_text())
            summary = json.loads((final / "summary.json").read_text())
        except (OSError, ValueError):
            raise FileExistsError(
                f"{final} exists but holds no readable {IDENTITY_FILE} and summary.json (not this version's "
                "demos.generate output); pass a new --out, or --overwrite to replace it"
            ) from None
        diff = differences(old if isinstance(old, dict) else {}, identity)
        if diff:
            raise FileExistsError(
                f"{final} holds a finished generation with other settings ({'; '.join(diff[:2])}); "
                "pass a new --out, or --overwrite to replace it"
            )
        return FinishedGeneration(summary)
    if tmp.exists() and overwrite:
        shutil.rmtree(tmp)
    if tmp.is_dir():
        try:
            old = json.loads((tmp / IDENTITY_FILE).read_text())
        except (OSError, ValueError):
            old = {}
        diff = differences(old if isinstance(old, dict) else {}, identity)
        if diff:
            raise FileExistsError(
                f"{tmp} holds an interrupted generation with other settings ({'; '.join(diff[:2])}); "
                "pass a new --out, or --overwrite to discard it"
            )
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / IDENTITY_FILE).write_text(json.dumps(identity, indent=2))
    done = _finished_parts(tmp)
    earlier = [r for recs in done.values() for r in recs]
    tried = {r["seed"] for r in earlier}
    kept_before = sum(r["kept"] for r in earlier)
    todo = [s for s in range(cfg.seed_start, cfg.seed_start + cfg.attempts) if s not in tried]
    session = len({n.split("w")[0] for n in done})
    names = [f"s{session:03d}w{w}" for w in range(cfg.workers)]
    while any((tmp / f"{n}{ATTEMPTS_SUFFIX}").exists() for n in names):
        session += 1
        names = [f"s{session:03d}w{w}" for w in range(cfg.workers)]
    t0 = time.perf_counter()
    bar = tqdm(total=cfg.num, initial=kept_before, desc=f"demos {cfg.env_id}", unit="demo", disable=not progress)
    attempted = [len(earlier)]

    def on_event(ev):
        attempted[0] += 1
        if ev[1]:
            bar.update(1)
        bar.set_postfix(attempted=attempted[0])

    try:
        if kept_before < cfg.num and todo:
            if cfg.workers == 1:
                with limit_blas(1):
                    _worker(cfg, str(tmp), names[0], todo, [0, kept_before, 0], _NoLock(), _Callback(on_event))
            else:
                _run_workers(cfg, tmp, names, todo, kept_before, on_event)
    finally:
        bar.close()
    parts = _finished_parts(tmp)
    recs = sorted((r for rs in parts.values() for r in rs), key=lambda r: r["seed"])
    kept = [r["seed"] for r in recs if r["kept"]]
    if not kept:  # nothing to merge: no directory that claims demos (the tried seeds stay logged)
        raise NoDemos(
            f"{cfg.env_id}: none of {len(recs)} seeds from {cfg.seed_start} was solved; "
            f"the attempts are logged in {tmp} (pass --overwrite to discard them)"
        )
    _merge(tmp, [n for n, rs in parts.items() if any(r["kept"] for r in rs)], parts)
    seconds = time.perf_counter() - t0
    summary = dict(
        env_id=cfg.env_id,
        split=cfg.split,
        seed_start=cfg.seed_start,
        requested=cfg.num,
        attempted=len(recs),
        succeeded=len(kept),
        seeds=kept,
        failed_seeds={str(r["seed"]): r["reason"] for r in recs if not r["kept"] and r["reason"] is not None},
        seconds=round(seconds, 2),
        demos_per_minute=round(60 * (len(kept) - kept_before) / max(seconds, 1e-9), 1),
        resumed_attempts=len(earlier),
        workers=cfg.workers,
    )
    (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    os.replace(tmp, final)  # the one step that makes the generation finished
    return summary


class NoDemos(RuntimeError):
    """No seed of a generation was solved: nothing is recorded as finished."""


def _run_workers(cfg, tmp: Path, names, todo, kept_before, on_event) -> None:
    """``cfg.workers`` processes share ``todo``. On Ctrl-C they stop after closing their files
    (the signal is forwarded to them; one that does not stop within 60 s is killed, and
    :func:`_finished_parts` drops what it left half-written)."""
    import queue as queue_mod

    ctx = worker_procs.context()
    counters = ctx.Array("i", [0, kept_before, 0])
    lock = ctx.Lock()
    events = ctx.Queue()
    procs = worker_procs.start_processes(
        _process_worker, [(cfg, str(tmp), n, todo, counters, lock, events) for n in names]
    )

    def drain(timeout: float) -> None:
        try:
            on_event(events.get(timeout=timeout))
        except queue_mod.Empty:
            pass

    try:
        while any(p.is_alive() for p in procs):
            drain(0.2)
    except KeyboardInterrupt:
        counters[2] = 1
        worker_procs.stop_processes(procs, grace_s=60)
        raise
    for p in procs:
        p.join()
    while True:  # the events of the last seeds (progress only: the summary reads the logs)
        try:
            on_event(events.get_nowait())
        except queue_mod.Empty:
            break
    bad = [p.exitcode for p in procs if p.exitcode != 0]
    if bad:
        raise RuntimeError(f"a demo worker exited with code {bad[0]}")


def _merge(tmp: Path, names: list[str], parts: dict[str, list[dict]]) -> None:
    """Merge the parts' trajectory files and keyframe logs into ``trajectories.*`` / ``keyframes.json``
    (episodes in seed order: the same files whatever the sessions and workers were)."""
    from mani_skill.trajectory.merge_trajectory import merge_trajectories

    order = sorted(names, key=lambda n: min(r["seed"] for r in parts[n] if r["kept"]))
    merge_trajectories(str(tmp / f"{TRAJ_NAME}.h5"), [str(tmp / f"{n}.h5") for n in order])
    _sort_episodes(tmp / f"{TRAJ_NAME}.h5")
    keyframes = {str(r["seed"]): r["keyframes"] for rs in parts.values() for r in rs if r["kept"]}
    for n in parts:
        for suffix in (".h5", ".json", ATTEMPTS_SUFFIX):
            (tmp / f"{n}{suffix}").unlink(missing_ok=True)
    (tmp / "keyframes.json").write_text(json.dumps(dict(sorted(keyframes.items(), key=lambda kv: int(kv[0])))))


def _sort_episodes(h5_path: Path) -> None:
    """Renumber the merged episodes in seed order (``traj_0`` = the lowest seed)."""
    import h5py

    json_path = h5_path.with_suffix(".json")
    meta = json.loads(json_path.read_text())
    eps = meta["episodes"]
    order = sorted(range(len(eps)), key=lambda i: eps[i]["episode_seed"])
    if order == list(range(len(eps))):
        return
    with h5py.File(h5_path, "r+") as f:
        for i in range(len(eps)):
            f.move(f"traj_{i}", f"tmp_{i}")
        for new, old in enumerate(order):
            f.move(f"tmp_{old}", f"traj_{new}")
    meta["episodes"] = [dict(eps[old], episode_id=new) for new, old in enumerate(order)]
    json_path.write_text(json.dumps(meta, indent=2))


def main(argv=None) -> int:
    import maniskill_tasks

    parser = argparse.ArgumentParser(prog="python -m demos.generate", description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, help=f"one of {', '.join(maniskill_tasks.task_names())}")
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
        if not args.out.strip():
            raise ValueError("--out is empty; pass a directory (e.g. --out demos_out)")
        if Path(args.out).exists() and not Path(args.out).is_dir():
            raise ValueError(f"--out {args.out} is a file; pass a directory")
        cfg = GenerateConfig(env_id, args.num, args.seed_start, args.max_attempts, args.workers, args.split)
        from sgr.utils.paths import check_out_dir

        check_out_dir(args.out)  # one line for a path that cannot be made or written
        summary = generate(cfg, args.out, overwrite=args.overwrite)
    except (ValueError, FileExistsError) as e:
        print(f"demos.generate: {e}", file=sys.stderr)
        return 2
    except NoDemos as e:
        print(f"demos.generate: {e}", file=sys.stderr)
        return 1
    where = Path(args.out) / cfg.env_id
    if isinstance(summary, FinishedGeneration):
        print(
            f"{summary['env_id']}: already recorded with these settings ({summary['succeeded']}/"
            f"{summary['attempted']} succeeded) in {where}; nothing to do"
        )
    else:
        print(
            f"{summary['env_id']}: {summary['succeeded']}/{summary['attempted']} succeeded in {summary['seconds']} s "
            f"({summary['demos_per_minute']} demos/min, {cfg.workers} worker(s)) -> {where}"
        )
    return 0 if summary["succeeded"] == cfg.num else 1


cli = command(main, "demos.generate")

if __name__ == "__main__":
    cli()
