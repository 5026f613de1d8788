"""Episodes per minute with 1, 2, ... evaluation workers, on a protocol run's checkpoint.

    python -m eval.bench --run runs/demo-ReachShape [--method sgr] [--episodes 16] [--workers 1 2]

Runs the same episodes (seeds from 3,000,000, disjoint from the protocol's) through the
protocol's own ``Runner`` once per worker count and prints, per count, the wall-clock
episodes per minute including the start-up (processes, env, policy), the rate after the
first episode of every worker finished (steady state), and the speed-up over the first
count. The episodes are not added to the run's ``episodes.jsonl``; ``--out FILE`` writes
the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

BENCH_SEED_START = 3_000_000
"""episode seeds of the benchmark (the protocol uses 1,000,000 and 2,000,000 upwards)"""


def measure(run: Path, method: str, seed: int, episodes: int, workers: int, device: str = "cpu") -> dict:
    """Evaluate ``episodes`` episodes of ``method``'s last checkpoint with ``workers`` workers."""
    from eval import protocol
    from sgr import train as trainer

    meta = json.loads((run / "protocol.json").read_text())
    ckpts = trainer.checkpoint_paths(protocol.train_dir(run, method, seed))
    if not ckpts:
        raise ValueError(f"{protocol.train_dir(run, method, seed)}: no checkpoints; run eval.protocol first")
    step = ckpts[-1][0]
    units = [protocol.Unit(method, seed, step, "seen", BENCH_SEED_START + i, "bench") for i in range(episodes)]
    protocol._CACHE.clear()  # every count pays its own start-up
    runner = protocol.Runner("local", workers, None)
    t0 = time.perf_counter()
    done, successes = [], 0
    try:
        for rec in runner.map(units, meta["env_id"], run, meta["cameras"], device):
            done.append(time.perf_counter() - t0)
            successes += rec["success"]
    finally:
        runner.close()
    wall = done[-1]
    first = done[min(workers, episodes) - 1]
    steady_n = episodes - min(workers, episodes)
    return dict(workers=workers, episodes=episodes, method=method, checkpoint=step, wall_s=round(wall, 2),
                episodes_per_minute=round(60 * episodes / wall, 2),
                steady_episodes_per_minute=round(60 * steady_n / (wall - first), 2) if steady_n and wall > first
                else None,
                successes=successes)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="an eval.protocol run directory with trained checkpoints")
    ap.add_argument("--method", default="sgr")
    ap.add_argument("--seed", type=int, default=0, help="training seed whose last checkpoint is evaluated")
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", help="write the figures to this JSON file")
    a = ap.parse_args(argv)
    run = Path(a.run)
    try:
        if not (run / "protocol.json").is_file():
            raise ValueError(f"{run}: no protocol.json; pass a directory written by eval.protocol")
        if a.episodes < 1 or any(w < 1 for w in a.workers):
            raise ValueError("--episodes and --workers must be >= 1")
        rows = []
        for w in a.workers:
            r = measure(run, a.method, a.seed, a.episodes, w, a.device)
            r["speedup"] = round(r["episodes_per_minute"] / rows[0]["episodes_per_minute"], 2) if rows else 1.0
            rows.append(r)
            steady = r["steady_episodes_per_minute"]
            print(f"workers {w}: {r['episodes']} episodes in {r['wall_s']} s = {r['episodes_per_minute']} episodes/min "
                  f"(steady state {steady if steady is not None else '-'}), speed-up {r['speedup']}x, "
                  f"{r['successes']} successes", flush=True)
    except ValueError as e:
        print(f"eval.bench: {e}", file=sys.stderr)
        return 2
    if a.out:
        Path(a.out).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
