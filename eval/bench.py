"""Episodes per minute with 1, 2, ... evaluation workers, on a protocol run's checkpoint.

    python -m eval.bench --run runs/demo-ReachShape [--method sgr] [--episodes 16] [--workers 1 2]
        [--repeats 3] [--threads 1] [--out bench.json]

Runs the same episodes (seeds from 3,000,000, disjoint from the protocol's) through the
protocol's own ``Runner`` once per worker count and repeat, the counts taking turns so
that a machine's drift touches them alike. Per measurement it prints the wall-clock
episodes per minute including the start-up (processes, env, policy), the rate after the
first ``workers`` episodes finished (the steady state; records do not say which worker
ran them, so a slow-starting worker can still be inside that window, which only lowers
the rate), and the cores one episode kept
busy (its process's CPU time over its wall time); then, per count, the medians over the
repeats and their speed-up over the first count. By default the counts run as
``eval.protocol`` runs them (1 worker in-process with every core, N workers with
cores / N threads each); ``--threads T`` runs every count in a pool with T threads per
worker, which shows how the pool itself scales. The episodes are not added to the
run's ``episodes.jsonl``; ``--out FILE`` writes every measurement and the medians as JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from sgr.checkpoint import CheckpointError
from sgr.utils.interrupt import command

BENCH_SEED_START = 3_000_000
"""episode seeds of the benchmark (the protocol uses 1,000,000 and 2,000,000 upwards)"""


def measure(
    run: Path,
    method: str,
    seed: int,
    episodes: int,
    workers: int,
    device: str = "cpu",
    threads: int | None = None,
) -> dict:
    """Evaluate ``episodes`` episodes of ``method``'s last checkpoint with ``workers`` workers."""
    from eval import protocol
    from eval.protocol import executor
    from sgr.checkpoint import checkpoint_paths, read_checkpoint

    meta = json.loads((run / "protocol.json").read_text())
    ckpts = checkpoint_paths(protocol.train_dir(run, method, seed))
    if not ckpts:
        raise ValueError(f"{protocol.train_dir(run, method, seed)}: no checkpoints; run eval.protocol first")
    step = ckpts[-1][0]
    trained = read_checkpoint(ckpts[-1][1])["config"]["model"]["method"]
    if trained != method:
        raise ValueError(
            f"{ckpts[-1][1]} is a {trained!r} checkpoint, not {method!r}; pass --method {trained} or "
            "the run directory of that method"
        )
    units = [protocol.Unit(method, seed, step, "seen", BENCH_SEED_START + i, "bench") for i in range(episodes)]
    executor._CACHE.clear()  # every count pays its own start-up
    runner = protocol.Runner("local", workers, None, threads)
    t0 = time.perf_counter()
    done, seconds, cpu, successes = [], [], [], 0
    try:
        for rec in runner.map(units, meta["env_id"], run, meta["cameras"], device):
            done.append(time.perf_counter() - t0)
            seconds.append(rec["seconds"])
            cpu.append(rec["cpu_seconds"])
            successes += rec["success"]
    except BaseException:
        runner.terminate()
        raise
    runner.close()
    wall = done[-1]
    first = done[min(workers, episodes) - 1]
    steady_n = episodes - min(workers, episodes)
    return dict(
        workers=workers,
        threads=threads,
        episodes=episodes,
        method=method,
        checkpoint=step,
        wall_s=round(wall, 2),
        episodes_per_minute=round(60 * episodes / wall, 2),
        steady_episodes_per_minute=round(60 * steady_n / (wall - first), 2) if steady_n and wall > first else None,
        seconds_per_episode=round(sum(seconds) / episodes, 3),
        cores_per_episode=round(sum(cpu) / max(sum(seconds), 1e-9), 2),
        successes=successes,
    )


def summarize(rows: list[dict]) -> list[dict]:
    """Per (precision, worker count), in first-seen order: medians over repeats and speed-ups over the first."""
    out = []
    for prec, w in dict.fromkeys((r.get("precision", "trained"), r["workers"]) for r in rows):
        mine = [r for r in rows if r["workers"] == w and r.get("precision", "trained") == prec]
        steady = [r["steady_episodes_per_minute"] for r in mine if r["steady_episodes_per_minute"] is not None]
        out.append(
            dict(
                precision=prec,
                workers=w,
                repeats=len(mine),
                episodes_per_minute=round(statistics.median(r["episodes_per_minute"] for r in mine), 2),
                steady_episodes_per_minute=round(statistics.median(steady), 2) if steady else None,
                cores_per_episode=round(statistics.median(r["cores_per_episode"] for r in mine), 2),
            )
        )
    for s in out:
        s["speedup"] = round(s["episodes_per_minute"] / out[0]["episodes_per_minute"], 2)
        base = out[0]["steady_episodes_per_minute"]
        s["steady_speedup"] = (
            round(s["steady_episodes_per_minute"] / base, 2)
            if base and s["steady_episodes_per_minute"] is not None
            else None
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="an eval.protocol run directory with trained checkpoints")
    ap.add_argument("--method", default="sgr")
    ap.add_argument("--seed", type=int, default=0, help="training seed whose last checkpoint is evaluated")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--device", default="cpu")
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="threads per worker, every count in a process pool (default: as eval.protocol runs: "
        "1 worker in-process with every core, N workers with cores/N each)",
    )
    ap.add_argument("--repeats", type=int, default=1, help="measure every count this many times, taking turns")
    ap.add_argument(
        "--precision",
        nargs="+",
        default=None,
        choices=("fp32", "bf16", "fp16"),
        help="the policy acts in each of these precisions in turn (default: the one it trained in)",
    )
    ap.add_argument("--out", help="write the figures to this JSON file")
    a = ap.parse_args(argv)
    run = Path(a.run)
    try:
        if not (run / "protocol.json").is_file():
            raise ValueError(f"{run}: no protocol.json; pass a directory written by eval.protocol")
        if a.out:
            from sgr.utils.paths import check_out_file

            check_out_file(a.out)
        if (
            a.episodes < 1
            or a.repeats < 1
            or any(w < 1 for w in a.workers)
            or (a.threads is not None and a.threads < 1)
        ):
            raise ValueError("--episodes, --repeats, --workers and --threads must be >= 1")
        rows = []
        import os

        from eval.protocol.executor import PRECISION_ENV

        precisions = a.precision or [None]
        for rep in range(a.repeats):
            for prec, w in ((p, w) for p in precisions for w in a.workers):
                if prec is None:
                    os.environ.pop(PRECISION_ENV, None)
                else:
                    os.environ[PRECISION_ENV] = prec  # read where the policy is loaded, worker processes too
                try:
                    r = measure(run, a.method, a.seed, a.episodes, w, a.device, a.threads)
                finally:
                    os.environ.pop(PRECISION_ENV, None)
                r["repeat"], r["precision"] = rep, prec or "trained"
                rows.append(r)
                steady = r["steady_episodes_per_minute"]
                label = f"{prec}, " if prec else ""
                print(
                    f"{label}workers {w}: {r['episodes']} episodes in {r['wall_s']} s = {r['episodes_per_minute']} "
                    f"episodes/min (steady state {steady if steady is not None else '-'}), "
                    f"{r['seconds_per_episode']} s and {r['cores_per_episode']} cores an episode, "
                    f"{r['successes']} successes",
                    flush=True,
                )
    except (ValueError, CheckpointError) as e:
        print(f"eval.bench: {e}", file=sys.stderr)
        return 2
    summary = summarize(rows)
    for s in summary:
        label = "" if s["precision"] == "trained" else f"{s['precision']}, "  # as each measurement's line
        steady = s["steady_episodes_per_minute"]
        steady = "-" if steady is None else f"{steady} ({s['steady_speedup']}x)"
        print(
            f"median of {s['repeats']}, {label}workers {s['workers']}: {s['episodes_per_minute']} episodes/min "
            f"({s['speedup']}x), steady state {steady}, {s['cores_per_episode']} cores an episode"
        )
    if a.out:
        Path(a.out).write_text(json.dumps(dict(measurements=rows, medians=summary), indent=2))
    return 0


cli = command(main, "eval.bench")

if __name__ == "__main__":
    cli()
