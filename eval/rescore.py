"""Score a finished protocol run's chosen checkpoints on another range of final scenes.

    python -m eval.rescore RUN [--final-start SEED] [--final-episodes N] [--out DIR] [--workers N]

A design (a budget, a loss weight, an augmentation) chosen by looking at a run's final episodes
makes those episodes part of its development: their success overstates. This command takes the
checkpoints that the run's *selection* episodes chose (``RUN/results.json``, ``chosen_checkpoints``),
loads them from ``RUN/train`` and scores them on ``N`` new final scenes from ``SEED`` on (default:
the scenes just after the run's own final range, as many as it had), disjoint from the run's demos,
selection and final seeds. Nothing is trained, and ``RUN`` is read, not written. The result is a run
directory of its own (default ``RUN-final<SEED>``) with the protocol's files (``protocol.json``,
which records ``rescore_of`` and the range, ``episodes.jsonl``, ``results.json``, ``leaderboard.md``),
so that ``eval.leaderboard`` reads it like any run; a rerun resumes it.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from eval.protocol.presets import DEMO_SEED_START, SELECT_SEED_START, ProtocolPreset
from sgr.utils.interrupt import command


class RescoreError(ValueError):
    """The run cannot be re-scored as asked; the message is one line naming the fix."""


def _read_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RescoreError(f"{path} is missing: {what}") from None
    except ValueError as e:
        raise RescoreError(f"{path} is not readable JSON ({e})") from None
    if not isinstance(data, dict):
        raise RescoreError(f"{path} holds no JSON object")
    return data


def planned(run: Path, final_start: int | None = None, final_episodes: int | None = None) -> dict:
    """What re-scoring ``run`` means: its identity, the chosen checkpoints and the new range, checked.

    Returns ``dict(protocol, preset, chosen, final_start)``: ``chosen`` maps ``(method, seed)`` to the
    checkpoint steps its selection chose. ``RescoreError`` (one line) for a run that is not a finished
    single-task protocol run, a checkpoint that is gone, or a range that meets the run's own seeds."""
    from eval.protocol.pipeline import ORACLE, train_dir
    from eval.protocol.run import recorded_final_start
    from sgr.checkpoint import checkpoint_paths

    run = Path(run)
    protocol = _read_json(run / "protocol.json", "pass a run directory of eval.protocol (--out of a finished run)")
    if "tasks" in protocol or (run / "tasks").is_dir():
        raise RescoreError(
            f"{run} is a multi-task run: re-score one of its tasks' directories is not supported; re-score a "
            "single-task run (eval.protocol --task)"
        )
    results = _read_json(run / "results.json", "the run has not finished (rerun its eval.protocol command first)")
    try:
        recorded = dict(protocol["preset"])
        recorded["seeds"] = tuple(recorded.get("seeds", ()))
        preset = ProtocolPreset(**recorded)
    except (KeyError, TypeError, ValueError) as e:
        raise RescoreError(f"{run / 'protocol.json'}: its preset is not readable ({e})") from None
    if preset.scenes == "demos":
        raise RescoreError(
            f"{run} scores its training demos' scenes (scenes='demos', a fit): it has no final range to move"
        )
    if final_episodes is not None:
        if final_episodes < 1:
            raise RescoreError(f"--final-episodes {final_episodes}: must be >= 1")
        preset = replace(preset, final_episodes=final_episodes)
    old_start = recorded_final_start(protocol)
    old_end = old_start + int(protocol["preset"]["final_episodes"])
    start = old_end if final_start is None else final_start
    if start < 0:
        raise RescoreError(f"--final-start {start}: an episode seed is >= 0")
    new = (start, start + preset.final_episodes)
    used = {
        "demo": (DEMO_SEED_START, DEMO_SEED_START + 3 * preset.demos),  # the demos' seeds, failed tries included
        "selection": (SELECT_SEED_START, SELECT_SEED_START + preset.select_episodes),
        "final": (old_start, old_end),
    }
    for name, (lo, hi) in used.items():
        if new[0] < hi and lo < new[1]:
            raise RescoreError(
                f"--final-start {start}: seeds {new[0]}-{new[1] - 1} meet the run's {name} seeds {lo}-{hi - 1}; "
                f"choose a start from {old_end} on"
            )
    chosen: dict[tuple[str, int], list[int]] = {}
    for method, entry in (results.get("methods") or {}).items():
        if method == ORACLE:
            continue
        for seed, steps in (entry.get("chosen_checkpoints") or {}).items():
            chosen[(method, int(seed))] = [int(s) for s in steps]
    if not chosen:
        raise RescoreError(f"{run / 'results.json'} names no chosen checkpoint of a trained method")
    for (method, seed), steps in chosen.items():
        have = dict(checkpoint_paths(train_dir(run, method, seed)))
        gone = [s for s in steps if s not in have]
        if gone:
            raise RescoreError(
                f"{train_dir(run, method, seed)} lacks the chosen checkpoint(s) {gone}: a run whose train/ "
                "was deleted (or a committed results/ copy) cannot be re-scored; rerun its training"
            )
    return dict(protocol=protocol, preset=preset, chosen=chosen, final_start=start)


def rescore(
    run: Path,
    out: Path | None = None,
    final_start: int | None = None,
    final_episodes: int | None = None,
    workers: int = 1,
    device: str = "auto",
    oracle: bool = True,
    progress: bool = True,
) -> tuple[Path, dict]:
    """Score ``run``'s chosen checkpoints on the new range (:func:`planned`); returns (out, results)."""
    from eval.protocol.executor import Runner
    from eval.protocol.records import RunClock, latest_episodes, load_episodes
    from eval.protocol.run import Protocol
    from sgr.utils.paths import check_out_dir, run_lock
    from sgr.utils.phases import merged, phase, recording

    run = Path(run)
    plan = planned(run, final_start, final_episodes)
    protocol, preset, chosen, start = plan["protocol"], plan["preset"], plan["chosen"], plan["final_start"]
    out = Path(out) if out is not None else run.parent / f"{run.name}-final{start}"
    if out.resolve() == run.resolve():
        raise RescoreError(f"--out {out} is the run itself: a re-score writes a directory of its own")
    check_out_dir(out)
    methods = list(dict.fromkeys(m for m, _ in chosen))
    preset = replace(preset, seeds=tuple(dict.fromkeys(s for _, s in chosen)))
    options = dict(protocol.get("train_options") or {})
    proto = Protocol(
        protocol["env_id"],
        methods,
        preset,
        out,
        Runner("local", workers, None),
        device=device,
        cameras=protocol.get("cameras"),
        progress=progress,
        oracle=oracle,
        train_options=options,
        obstacles=protocol.get("obstacles", "robot"),
        train_root=run,
        final_start=start,
    )
    with run_lock(out, "--out", what="eval.rescore"), RunClock(out / "results.json") as clock, recording() as timed:
        proto.write_identity(rescore_of=str(run))
        recs = latest_episodes(load_episodes(proto.episodes_path))
        with phase("final episodes"):
            results = proto.finish(recs, chosen)
        proto.runner.close()
        results["rescore_of"] = str(run)
        results["final_episode_seeds"] = [start, start + preset.final_episodes]
        results["seconds"] = clock.seconds()
        results["phases"] = merged(proto.earlier_phases(), timed.seconds)
        proto.write_results(results, load_episodes(proto.episodes_path), chosen)
    return out, results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m eval.rescore",
        description="Score a finished eval.protocol run's chosen checkpoints on another range of final scenes.",
    )
    parser.add_argument("run", help="a finished single-task run directory (eval.protocol --out)")
    parser.add_argument(
        "--final-start",
        type=int,
        default=None,
        help="the first final episode seed (default: just after the run's own final range)",
    )
    parser.add_argument("--final-episodes", type=int, default=None, help="default: as many as the run's")
    parser.add_argument("--out", default=None, help="default: RUN-final<SEED> beside the run")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--device", default="auto")
    parser.add_argument(
        "--oracle",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="score the planner's own keyframes on the new scenes too (that they are solvable)",
    )
    args = parser.parse_args(argv)
    from sgr.utils.paths import RunInUse

    try:
        if args.workers < 1:
            raise RescoreError(f"--workers {args.workers}: must be >= 1")
        out, results = rescore(
            Path(args.run),
            Path(args.out) if args.out else None,
            args.final_start,
            args.final_episodes,
            args.workers,
            args.device,
            args.oracle,
        )
    except (RescoreError, RunInUse, ValueError) as e:
        print(f"eval.rescore: {e}", file=sys.stderr)
        return 2
    print((out / "leaderboard.md").read_text())
    lo, hi = results["final_episode_seeds"]
    print(f"re-scored {args.run} on final seeds {lo}-{hi - 1}: {out / 'results.json'} ({results['seconds']} s)")
    return 0


cli = command(main, "eval.rescore")

if __name__ == "__main__":
    cli()
