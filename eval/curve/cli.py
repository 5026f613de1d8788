"""``python -m eval.curve``: the command line (a budget curve, a demo curve, or ``--merge``)."""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from eval.curve.merge import merged_table
from eval.curve.plots import plot_curve, plot_demo_curve
from eval.curve.run import budget_preset, run_curve, run_demo_curve
from sgr.utils.interrupt import command


def main(argv=None) -> int:
    import maniskill_tasks

    parser = argparse.ArgumentParser(
        prog="python -m eval.curve", description="Success against training budget, or against the number of demos."
    )
    parser.add_argument("--task", default=None, help="the task (with --steps or --demos)")
    parser.add_argument("--methods", nargs="+", default=["sgrv2", "pointnext-lfs"])
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--steps", nargs="+", type=int, default=None, help="budgets (default 250 500 1000 2000)")
    which.add_argument("--demos", nargs="+", type=int, default=None, help="demo counts: a protocol run for each")
    which.add_argument("--merge", nargs="+", default=None, metavar="RUN", help="runs' curves into one --out TABLE.md")
    parser.add_argument("--preset", default="cpu", help="the protocol preset: demos, sizes, final episodes")
    parser.add_argument("--final-episodes", type=int, default=None, help="episodes per split and budget")
    parser.add_argument("--seed", type=int, default=0, help="the training seed")
    parser.add_argument("--out", default=None, help="run directory (default runs/curve-<task>-<preset>)")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--no-progress", action="store_true")
    from sgr.train_args import add_train_options

    add_train_options(parser, "encoder", "encoder-size", "feat-drop")  # as sgr.train and eval.protocol have them
    args = parser.parse_args(argv)
    command = shlex.join(["python", "-m", "eval.curve", *(sys.argv[1:] if argv is None else argv)])
    if args.merge is not None:
        return _merge_main(args.merge, args.out)
    from eval.protocol.presets import PRESETS

    try:
        if args.task is None:
            raise ValueError("give --task T (to run a curve) or --merge RUN ... --out TABLE.md (to merge curves)")
        env_id = maniskill_tasks.resolve_task(args.task)
        if args.preset not in PRESETS:
            raise ValueError(f"--preset {args.preset!r}: choose from {', '.join(PRESETS)}")
        from sgr.policies import method_names

        unknown = [m for m in args.methods if m not in method_names()]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; choose from {list(method_names())}")
        if args.demos is not None:
            if not args.demos or any(n < 1 for n in args.demos) or len(set(args.demos)) != len(args.demos):
                raise ValueError(f"--demos {args.demos}: give distinct positive demo counts")
            from eval.protocol.presets import task_preset

            preset = task_preset(args.preset, [env_id])
        else:
            args.steps = args.steps or [250, 500, 1000, 2000]
            preset = budget_preset(args.preset, env_id, args.steps)
        preset = replace(preset, seeds=(args.seed,))
        if args.final_episodes is not None:
            preset = replace(preset, final_episodes=args.final_episodes)
        for n in args.demos or []:
            replace(preset, demos=n)  # each count's preset validates (the fit preset's episodes <= demos)
        from eval.protocol.run import check_train_options
        from sgr.utils.paths import check_out_dir

        check_train_options(args.methods, args.encoder, None, None, args.feat_drop)  # before --out is made
        run = Path(args.out or f"runs/curve-{env_id[:-3]}-{args.preset}")
        check_out_dir(run)
    except ValueError as e:
        print(f"eval.curve: {e}", file=sys.stderr)
        return 2
    options = {"encoder": args.encoder, "encoder_size": args.encoder_size, "feat_drop": args.feat_drop}
    from eval.protocol.run import ProtocolMismatch
    from sgr.utils.paths import RunInUse, run_lock

    try:
        with run_lock(run):
            if args.demos is not None:
                curve = run_demo_curve(
                    env_id,
                    args.methods,
                    preset,
                    sorted(args.demos),
                    run,
                    args.device,
                    command=command,
                    progress=not args.no_progress,
                    train_options=options,
                )
            else:
                curve = run_curve(
                    env_id,
                    args.methods,
                    preset,
                    sorted(args.steps),
                    run,
                    args.device,
                    not args.no_progress,
                    command=command,
                    train_options=options,
                )
    except (ProtocolMismatch, RunInUse) as e:
        print(f"eval.curve: {e}", file=sys.stderr)
        return 2
    print((run / "curve.md").read_text())
    plot = run / ("demos.png" if args.demos is not None else "budget.png")
    print(f"curve: {run / 'curve.json'}  plot: {plot}  ({curve['seconds']} s)")
    return 0


def _merge_main(runs: list[str], out: str | None) -> int:
    from sgr.utils.paths import check_out_file

    try:
        if out is None:
            raise ValueError("--merge needs --out TABLE.md (the plot goes beside it, TABLE.png)")
        table = check_out_file(out, suffix=".md")
        text, curve = merged_table(runs, out)
    except ValueError as e:
        print(f"eval.curve: {e}", file=sys.stderr)
        return 2
    plot = table.with_suffix(".png")
    (plot_demo_curve if "demos" in curve else plot_curve)(curve, plot)
    table.write_text(text)
    print(text)
    print(f"table: {table}  plot: {plot}")
    return 0


cli = command(main, "eval.curve")
