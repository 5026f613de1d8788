"""``python -m eval.protocol``: the command line."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from eval.protocol.executor import Runner
from eval.protocol.pipeline import ORACLE, TrainingFailed
from eval.protocol.presets import PRESET_OVERRIDES, PRESETS, task_preset
from eval.protocol.run import Protocol, ProtocolMismatch, check_train_options
from sgr.utils.interrupt import command


def main(argv=None) -> int:
    import maniskill_tasks

    parser = argparse.ArgumentParser(
        prog="python -m eval.protocol",
        description="The paper's evaluation protocol, end to end, resumable, with a leaderboard.",
    )
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--task", help="one task (ReachShape, OpenDoor, PickCube, ...)")
    which.add_argument(
        "--tasks",
        nargs="+",
        help="several tasks, or a group (household, generalization): one agent of each method trained on all "
        "their datasets, scored on each (eval.protocol.multitask)",
    )
    parser.add_argument(
        "--methods",
        nargs="+",
        default=["sgrv2", "pointnext-lfs"],
        help=f"methods to train and score (default: sgrv2 pointnext-lfs); '{ORACLE}' alone scores only the "
        "planner's keyframes, without demos or training",
    )
    parser.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="training seeds (default: the preset's)")
    for name in PRESET_OVERRIDES:
        parser.add_argument(f"--{name.replace('_', '-')}", type=int, default=None, help="default: the preset's")
    from sgr.train_args import add_train_options

    add_train_options(
        parser,
        "encoder",
        "encoder-size",
        "clip-weights",
        "weights",
        "yaw",
        "color-drop",
        "feat-drop",
        "grounding",
        "rotation-pool",
        "loss-rot",
        "precision",
        "compile",
    )  # as sgr.train has them
    parser.add_argument("--out", default=None, help="run directory (default runs/<task>-<preset>)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="discard what --out holds and start again (default: resume the same run, refuse another task or preset)",
    )
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--train-jobs",
        type=int,
        default=1,
        help="train up to N of the run's method/seed trainings at once, each in a process of its own with "
        "cores/N torch threads (default 1: one after another)",
    )
    parser.add_argument("--executor", default="local", choices=["local", "ray"])
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (default: start a local one)")
    parser.add_argument("--videos", type=int, default=0, help="save this many rollouts per method as mp4")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--cameras", nargs="+", default=None)
    parser.add_argument(
        "--obstacles",
        choices=("robot", "scene"),
        default="robot",
        help="what the rollout's RRTConnect moves avoid: the robot's own links (default) or also the scene's "
        "point cloud (maniskill_tasks.keyframe.KeyframeActionWrapper)",
    )
    parser.add_argument(
        "--oracle",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="score the planner's own keyframes on the final episodes too (the 'oracle' row)",
    )
    args = parser.parse_args(argv)
    try:
        if args.tasks:
            from eval.protocol.multitask import resolve_tasks

            env_ids = resolve_tasks(args.tasks)
        else:
            env_ids = [maniskill_tasks.resolve_task(args.task)]
        from sgr.policies import method_names

        if ORACLE in args.methods:  # the planner's keyframes alone: no demos, no training
            if args.methods != [ORACLE] or not args.oracle:
                raise ValueError(
                    f"{ORACLE!r} is not a trained method: pass --methods {ORACLE} alone to score only the "
                    "planner's keyframes (its row is on by default beside trained methods; --no-oracle drops it)"
                )
            if len(env_ids) > 1:
                raise ValueError(f"--methods {ORACLE} scores one task at a time (--task), not a multi-task agent")
            if PRESETS[args.preset].scenes == "demos":
                raise ValueError(
                    f"--preset {args.preset} scores the training demos' scenes; --methods {ORACLE} has none"
                )
            args.methods = []
        unknown = [m for m in args.methods if m not in method_names()]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; choose from {list(method_names())}")
        preset = task_preset(args.preset, env_ids)  # the household budget of a preset, where it has one
        if args.seeds:
            if any(s < 0 for s in args.seeds):
                raise ValueError(f"--seeds {' '.join(map(str, args.seeds))}: a training seed is >= 0")
            if len(set(args.seeds)) < len(args.seeds):
                raise ValueError(
                    f"--seeds {' '.join(map(str, args.seeds))}: a seed given twice would count one run twice; "
                    "give each seed once"
                )
            preset = replace(preset, seeds=tuple(args.seeds))
        changes = {k: getattr(args, k) for k in PRESET_OVERRIDES if getattr(args, k) is not None}
        if args.yaw is not None:
            changes["yaw_deg"] = args.yaw
        if args.color_drop is not None:
            changes["color_drop"] = args.color_drop
        if args.loss_rot is not None:
            changes["loss_rot"] = args.loss_rot
        if changes:
            preset = replace(preset, **changes)  # validated again in ProtocolPreset.__post_init__
        if args.workers < 1:
            raise ValueError(f"--workers {args.workers}: must be >= 1")
        if args.train_jobs < 1:
            raise ValueError(f"--train-jobs {args.train_jobs}: must be >= 1")
        check_train_options(args.methods, args.encoder, args.clip_weights, args.weights, args.feat_drop)
    except ValueError as e:
        print(f"eval.protocol: {e}", file=sys.stderr)
        return 2
    name = env_ids[0][:-3] if len(env_ids) == 1 else "-".join(args.tasks)
    run = Path(args.out or f"runs/{name}-{args.preset}")
    from sgr.utils.paths import check_out_dir

    try:
        check_out_dir(run)  # a file, or a path that cannot be made or written: one line
    except ValueError as e:
        print(f"eval.protocol: {e}", file=sys.stderr)
        return 2
    options = dict(
        device=args.device,
        cameras=args.cameras,
        videos=args.videos,
        oracle=args.oracle,
        obstacles=args.obstacles,
        compile=bool(args.compile),
        train_jobs=args.train_jobs,
        train_options=dict(
            encoder=args.encoder,
            encoder_size=args.encoder_size,
            clip_weights=args.clip_weights,
            weights=args.weights,
            grounding=args.grounding,
            rotation_pool=args.rotation_pool,
            feat_drop=args.feat_drop,
            precision=None if args.precision == "fp32" else args.precision,  # fp32: the runs before the option
        ),
    )
    runner = Runner(args.executor, args.workers, args.ray_address)
    if len(env_ids) > 1:
        from eval.protocol.multitask import MultiTaskProtocol

        proto = MultiTaskProtocol(env_ids, args.methods, preset, run, runner, **options)
    else:
        proto = Protocol(env_ids[0], args.methods, preset, run, runner, **options)
    from demos.generate import NoDemos
    from sgr.utils.paths import RunInUse

    try:
        results = proto.execute(overwrite=args.overwrite)  # checks the run's identity before anything else
    except (ProtocolMismatch, RunInUse, TrainingFailed) as e:
        print(f"eval.protocol: {e}", file=sys.stderr)
        return 2
    except NoDemos as e:  # the planner solved no scene: nothing to train on
        print(f"eval.protocol: {e}", file=sys.stderr)
        return 1
    print((run / "leaderboard.md").read_text())
    if results.get("phases"):
        from sgr.utils.phases import breakdown

        print(f"where the {results['seconds']} s went:")
        print("\n".join(breakdown(results["phases"], results["seconds"])))
    per_task = run / "tasks" / "*" if len(env_ids) > 1 else run
    print(
        f"results: {run / 'results.json'}  episodes: {per_task / 'episodes.jsonl'}  plots: {run / 'success.png'}, "
        f"{per_task / 'checkpoints.png'}  ({results['seconds']} s)"
    )
    return 0


cli = command(main, "eval.protocol")
