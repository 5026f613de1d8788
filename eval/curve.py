"""Success against training budget, or against the number of demos.

    python -m eval.curve --task ReachTarget --methods sgrv2 sgr pointnext-lfs peract \\
        --steps 250 500 1000 2000 4000 8000 [--preset cpu] [--out runs/curve-ReachTarget-cpu]
    python -m eval.curve --task ReachShape --methods sgrv2 pointnext-lfs --demos 5 10 20 100 480

Each method is trained once (one seed) to the largest budget, with a checkpoint at every
budget (the learning-rate schedule is the largest budget's), on the preset's demos and
dataset; each budget's checkpoint is scored on the preset's final episodes of every split,
with no selection (the budget is the variable). Training-batch error at each budget (the
translation error in metres and the rotation-bin accuracy the trainer logs, averaged over the
last 100 steps) sits beside it, with the error of predicting one constant position, so a method
that stays low shows whether it was still descending, and whether it had learned anything; and
the same checkpoint's error on demos recorded in the seen split's final scenes, never trained on
(``RUN/heldout``, :func:`eval.probe.heldout`), which tells a policy that learned the task from one
that learned its training scenes.

Writes ``RUN/curve.json`` (per method and budget: success per split, training seconds, batch
and held-out error), ``RUN/curve.md`` (the table) and ``RUN/budget.png`` (success against steps and against
training seconds, batch and held-out error against steps); episodes go to ``RUN/episodes.jsonl`` and a
rerun resumes as the protocol does.

``--demos N ...`` runs the whole protocol (its training budget, selection and final episodes)
once per demo count, in ``RUN/demos-<N>/``, and writes the success of each method at each count:
``RUN/curve.json`` and ``RUN/curve.md`` again, and ``RUN/demos.png``.

``--merge RUN ... --out TABLE.md`` puts the curves of several runs of one task (one run a method,
budget or demo curves alike) into one table, ``TABLE.md``, and one plot beside it, ``TABLE.png``;
the table's first line is its command, so a test can check it against the runs.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from dataclasses import replace
from functools import reduce
from pathlib import Path
from typing import Sequence

from sgr.utils.interrupt import command


def budget_preset(name: str, env_id: str, steps: list[int]):
    """The protocol preset ``name`` (for ``env_id``) trained to ``max(steps)`` with a checkpoint at each."""
    from eval.protocol.presets import task_preset

    if not steps or any(s < 1 for s in steps) or len(set(steps)) != len(steps):
        raise ValueError(f"--steps {steps}: give distinct positive step counts")
    every = reduce(math.gcd, steps)
    return replace(task_preset(name, [env_id]), iters=max(steps), save_every=every, last_k=1, top_k=1)


def _failures(recs: list[dict]) -> dict[str, int]:
    """``{category: count}`` of the failed episodes of ``recs`` (:func:`eval.protocol.records.failure_category`,
    without the oracle: a curve has none), in the tables' order."""
    from collections import Counter

    from eval.protocol.records import FAILURE_CATEGORIES, failure_category

    counts = Counter(c for c in map(failure_category, recs) if c)
    return {c: counts[c] for c in FAILURE_CATEGORIES if counts[c]}


BATCH_WINDOW = 100
"""Training steps the batch error of a budget averages: the logs in ``(step - 100, step]``."""


def _batch_error(train_dir: Path, step: int) -> dict:
    """The trainer's batch metrics at ``step`` (``metrics.jsonl``): translation error, rotation-bin
    accuracy and loss averaged over the logs of the last :data:`BATCH_WINDOW` steps (one batch of 8 is
    noisy), and the training seconds of the last log at or before ``step``."""
    path = train_dir / "metrics.jsonl"
    window = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if rec.get("step", math.inf) <= step:
                window.append(rec)
    if not window:
        return {}
    out = {"time_s": window[-1]["time_s"]} if "time_s" in window[-1] else {}
    window = [r for r in window if r["step"] > step - BATCH_WINDOW] or window[-1:]
    for k in ("trans_err_m", "rot_acc", "loss"):
        vals = [r[k] for r in window if k in r]
        if vals:
            out[k] = round(sum(vals) / len(vals), 6)
    return out


HELDOUT_DIR = "heldout"
"""A budget curve's held-out demos and dataset, ``RUN/heldout/{demos,data}``: demos recorded in the
seen split's final-episode scenes (the scenes its success is scored in), never trained on."""


def _heldout_error(checkpoint: Path, dataset: Path, device: str) -> dict:
    """The trainer's metrics of ``checkpoint`` on every sample of the held-out ``dataset``
    (:func:`eval.probe.heldout`); ``device``: the protocol's, resolved (``cpu``, ``cuda``)."""
    from eval.probe import heldout
    from sgr.checkpoint import load_policy

    return heldout(load_policy(checkpoint, device=device), dataset)


def heldout_constant_error(train_samples: Path, heldout_samples: Path) -> float:
    """Mean translation error (m) on the held-out samples of one constant position, the training
    targets' per-axis median (as recorded, unaugmented): the held-out error of a policy that learned
    nothing of where the target is."""
    import h5py
    import numpy as np

    with h5py.File(train_samples, "r") as f:
        median = np.median(np.asarray(f["action/pos"][:], np.float64), axis=0)
    with h5py.File(heldout_samples, "r") as f:
        targets = np.asarray(f["action/pos"][:], np.float64)
    return float(np.linalg.norm(targets - median, axis=1).mean())


def constant_error(samples: Path, train_config: dict, draws: int = 20_000, seed: int = 0) -> float:
    """Mean batch translation error (m) of a policy that predicts one constant position, the training
    targets' per-axis median (what an L1 loss converges to without the observation): the level of a
    batch error that has learned nothing of where the target is.

    The targets are drawn as training draws them (:mod:`sgr.data.dataset`): a random sample of
    ``samples`` (a dataset's ``samples.h5``), shifted by the SE(3) augmentation's translation when it
    is on (up to 10 tries to stay inside the workspace, else unshifted; the yaw turns about the
    target itself, so it does not move it). ``train_config``: the run's ``config.json``."""
    import h5py
    import numpy as np

    with h5py.File(samples, "r") as f:
        pos = np.asarray(f["action/pos"][:], np.float64)  # (S, 3)
    rng = np.random.default_rng(seed)
    targets = pos[rng.integers(0, len(pos), draws)]
    aug = train_config.get("augment", {})
    if aug.get("se3") and aug.get("translation", 0) > 0:
        lo, hi = np.split(np.asarray(train_config["model"]["bounds"], np.float64), 2)
        shifts = rng.uniform(-aug["translation"], aug["translation"], (10, draws, 3))
        moved = targets[None] + shifts
        inside = np.all((moved >= lo) & (moved <= hi), axis=-1)  # (10, draws)
        first = np.argmax(inside, axis=0)
        ok = inside.any(axis=0)
        targets = np.where(ok[:, None], moved[first, np.arange(draws)], targets)
    return float(np.linalg.norm(targets - np.median(targets, axis=0), axis=1).mean())


def main(argv=None) -> int:
    import maniskill_tasks

    parser = argparse.ArgumentParser(prog="python -m eval.curve", description=__doc__.splitlines()[0])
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


def run_curve(
    env_id: str,
    methods: list[str],
    preset,
    steps: list[int],
    run: Path,
    device: str,
    progress: bool,
    command: str | None = None,
    train_options: dict | None = None,
) -> dict:
    """Train, score every budget, write ``curve.json``, ``curve.md`` and ``budget.png``; the curve.
    ``train_options``: the trainer's (``encoder``, ``encoder_size``, ``feat_drop``), recorded in ``protocol.json``."""
    from eval.protocol.executor import Runner
    from eval.protocol.pipeline import ensure_dataset, ensure_trained, train_dir
    from eval.protocol.presets import Unit
    from eval.protocol.records import RunClock, _rate, latest_episodes, load_episodes
    from eval.protocol.run import Protocol

    proto = Protocol(
        env_id,
        methods,
        preset,
        run,
        Runner("local", 1, None),
        device=device,
        progress=progress,
        oracle=False,
        train_options=train_options,
    )
    proto.write_identity(curve_steps=steps)
    with RunClock(run / "curve.json") as clock:
        ds = ensure_dataset(env_id, run, preset.demos, 1, proto.cameras, progress, every_n=preset.every_n)
        seed = preset.seeds[0]
        ckpts = {
            m: dict(
                ensure_trained(run, [ds], m, seed, preset, proto.device, proto.cameras, proto.train_options, progress)
            )
            for m in methods
        }
        recs = latest_episodes(load_episodes(proto.episodes_path))
        units = [
            Unit(m, seed, step, split, e, "final")
            for m in methods
            for step in steps
            for split in proto.splits
            for e in proto.episode_seeds("final")
        ]
        proto._record(recs, units, f"{env_id} budgets")
        proto.runner.close()
        recs = latest_episodes(recs)
        from dataclasses import asdict

        held = None
        if preset.scenes != "demos":  # the fit preset's final scenes are its training demos: nothing held out
            held = ensure_dataset(
                env_id,
                run / HELDOUT_DIR,
                preset.final_episodes,
                1,
                proto.cameras,
                progress,
                every_n=preset.every_n,
                seed_start=proto.episode_seeds("final")[0],
            )
        out = {"env_id": env_id, "steps": steps, "splits": list(proto.splits), "preset": asdict(preset), "methods": {}}
        for m in methods:
            rows = {}
            for step in steps:
                mine = [r for r in recs if r["method"] == m and r["checkpoint"] == step]
                rows[str(step)] = dict(
                    success={s: round(_rate([r for r in mine if r["split"] == s]), 2) for s in proto.splits},
                    batch=_batch_error(train_dir(run, m, seed), step),
                    failures=_failures(mine),
                )
                if held is not None:
                    rows[str(step)]["heldout"] = _heldout_error(ckpts[m][step], held, proto.device)
            out["methods"][m] = rows
            config = train_dir(run, m, seed) / "config.json"
            if config.exists():
                constant = constant_error(ds / "samples.h5", json.loads(config.read_text()))
                out.setdefault("constant_trans_err_m", {})[m] = round(constant, 4)
        if held is not None:
            level = round(heldout_constant_error(ds / "samples.h5", held / "samples.h5"), 4)
            out["heldout_constant_trans_err_m"] = {m: level for m in methods}
        out.update(_chosen_options(proto.train_options))
        out["seed"] = seed
        out["seconds"] = clock.seconds()
        if command:
            out["command"] = command
        (run / "curve.json").write_text(json.dumps(out, indent=2))
        (run / "curve.md").write_text(render_curve(out))
    plot_curve(out, run / "budget.png")
    return out


def run_demo_curve(
    env_id: str,
    methods: list[str],
    preset,
    demos: list[int],
    run: Path,
    device: str,
    command: str | None = None,
    progress: bool = True,
    train_options: dict | None = None,
) -> dict:
    """The protocol at each demo count (``RUN/demos-<N>/``); ``curve.json``, ``curve.md``, ``demos.png``.
    ``seconds``: the sum of the counts' protocol runs' own (each summed over its invocations), so a
    count resumed, or trained by another process and placed here, is counted once at its full cost."""
    from eval.protocol.executor import Runner
    from eval.protocol.run import Protocol

    out = {"env_id": env_id, "demos": demos, "methods": {m: {} for m in methods}, "seconds_by_demos": {}}
    for n in demos:
        sub = replace(preset, demos=n, select_episodes=preset.select_episodes, final_episodes=preset.final_episodes)
        proto = Protocol(
            env_id,
            methods,
            sub,
            run / f"demos-{n}",
            Runner("local", 1, None),
            device=device,
            progress=progress,
            oracle=False,
            train_options=train_options,
        )
        results = proto._execute()  # under this curve's lock
        out["splits"] = results["splits"]
        out["seconds_by_demos"][str(n)] = results["seconds"]
        for m in methods:
            splits = results["methods"][m]["splits"]
            out["methods"][m][str(n)] = {"success": {s: splits[s]["mean"] for s in results["splits"]}}
    out.update(_chosen_options(train_options or {}))
    out["seed"] = preset.seeds[0]
    out["seconds"] = round(sum(out["seconds_by_demos"].values()), 1)
    if command:
        out["command"] = command
    (run / "curve.json").write_text(json.dumps(out, indent=2))
    (run / "curve.md").write_text(render_demo_curve(out))
    plot_demo_curve(out, run / "demos.png")
    return out


def _chosen_options(train_options: dict) -> dict:
    """``{"train_options": {...}}`` with the trainer options a run chose (``--encoder``,
    ``--encoder-size``, ``--feat-drop``; the defaults left out), or ``{}``: a merged table names a method trained with
    them by them (:func:`method_label`)."""
    chosen = {k: v for k, v in train_options.items() if v is not None and not (k == "grounding" and v == "auto")}
    return {"train_options": chosen} if chosen else {}


def curve_seed(curve: dict) -> int:
    """The training seed of a curve's run: its ``seed``, else its budget preset's (``preset.seeds``), else 0
    (curves written before either was recorded were all seed 0)."""
    if "seed" in curve:
        return int(curve["seed"])
    seeds = (curve.get("preset") or {}).get("seeds") or [0]
    return int(seeds[0])


def method_label(method: str, curve: dict) -> str:
    """``method`` as a merged table names it: with the trainer options its run chose and its training
    seed where not 0, as the command line gives them, for example ``sgr --encoder-size 512`` or
    ``sgrv2 --seed 1``, so two runs of one method with different encoders, or seeds, are two rows."""
    opts = curve.get("train_options") or {}
    seed = curve_seed(curve)
    return " ".join(
        [
            method,
            *(f"--{k.replace('_', '-')} {v}" for k, v in sorted(opts.items())),
            *([f"--seed {seed}"] if seed else []),
        ]
    )


def _provenance(curve: dict) -> str:
    """The command that made ``curve`` and its seconds, as the tables' last sentence (where recorded);
    for a merged curve, each run's."""
    if curve.get("sources"):
        return _sources_note(curve)
    parts = []
    if curve.get("command"):
        parts.append(f" Written by `{curve['command']}`")
    if "seconds" in curve:
        parts.append(
            f"{' in' if parts else ' In'} {curve['seconds']:,.0f} s over its invocations, demos and episodes included"
        )
    return "".join(parts) + ("." if parts else "")


def _constant_note(curve: dict) -> str:
    """The constant predictor's batch error (:func:`constant_error`), where the curve records it."""
    errs = curve.get("constant_trans_err_m") or {}
    if not errs:
        return ""
    vals = sorted(set(errs.values()))
    level = f"{vals[0]:.3f} m" if len(vals) == 1 else ", ".join(f"{m} {e:.3f} m" for m, e in errs.items())
    return (
        f" Predicting one constant position (the training targets' median, their augmentation included) "
        f"gives a batch translation error of {level}: a batch error at that level has learned nothing of "
        "where the target is."
    )


MERGE_HEADER = "<!-- written by: python -m eval.curve --merge {runs} --out {out} -->"


def merge_curves(runs: list[str], root: Path = Path(".")) -> dict:
    """One curve of the ``curve.json`` of ``runs`` (directories under ``root``): one task, all budget
    or all demo curves. A budget curve's method comes from one run (its budgets are checkpoints of
    one training); a demo curve's may come from several with different counts (each count is a
    protocol run of its own: counts trained in two processes, or in two sessions, make one curve).
    Its ``sources`` name each run, its methods, the command that made it and its seconds. Raises
    ``ValueError`` naming the run at fault."""
    if not runs:
        raise ValueError("--merge: name the runs whose curves to merge")
    curves = []
    for r in runs:
        path = root / r / "curve.json"
        try:
            curves.append(json.loads(path.read_text()))
        except (OSError, ValueError):
            raise ValueError(f"--merge {r}: no readable curve.json there; run eval.curve --out {r} first") from None
    envs = sorted({c["env_id"] for c in curves})
    if len(envs) > 1:
        raise ValueError(f"--merge: the runs are of different tasks ({', '.join(envs)}); merge one task's curves")
    kinds = {"demos" in c for c in curves}
    if len(kinds) > 1:
        raise ValueError("--merge: budget and demo curves cannot share a table; merge one kind")
    axis = "demos" if kinds == {True} else "steps"
    out: dict = {"env_id": envs[0], "splits": [], axis: [], "methods": {}, "sources": []}
    owner: dict[str, str] = {}
    for r, c in zip(runs, curves):
        c = {**c, "methods": {method_label(m, c): rows for m, rows in c["methods"].items()}}
        for key in ("constant_trans_err_m", "heldout_constant_trans_err_m"):
            if key in c:
                c[key] = {method_label(m, c): e for m, e in c[key].items()}
        for m, rows in c["methods"].items():
            if m in owner and axis == "steps":
                raise ValueError(
                    f"--merge: {m} is in both {owner[m]} and {r}; a budget curve is one training run, "
                    "merge one run a method"
                )
            both = sorted(set(rows) & set(out["methods"].get(m, {})), key=int)
            if both:
                raise ValueError(
                    f"--merge: {m} at {', '.join(both)} demos is in both {owner[m]} and {r}; "
                    "merge each count from one run"
                )
            owner[m] = f"{owner[m]} and {r}" if m in owner else r
            merged = {**out["methods"].get(m, {}), **rows}
            out["methods"][m] = {n: merged[n] for n in sorted(merged, key=int)}
        out["splits"] += [s for s in c["splits"] if s not in out["splits"]]
        out[axis] = sorted(set(out[axis]) | {int(v) for rows in c["methods"].values() for v in rows})
        for key in ("constant_trans_err_m", "heldout_constant_trans_err_m"):
            for m, e in (c.get(key) or {}).items():
                out.setdefault(key, {})[m] = e
        src = {"run": r, "methods": list(c["methods"])}
        src.update({k: c[k] for k in ("command", "seconds") if k in c})
        out["sources"].append(src)
    return out


def merged_table(runs: list[str], out: str, root: Path = Path(".")) -> tuple[str, dict]:
    """What ``--merge runs --out out`` writes to ``out``: the :data:`MERGE_HEADER` line, then the
    merged curve's table; and the merged curve (for its plot)."""
    curve = merge_curves(runs, root)
    return MERGE_HEADER.format(runs=" ".join(runs), out=out) + "\n" + render(curve), curve


def regenerate_merged(table: Path, root: Path = Path(".")) -> tuple[str, str]:
    """(what ``table`` holds, what its header's ``--merge`` command writes today), runs under ``root``."""
    from eval.leaderboard import header_command

    text, runs, out = header_command(table, MERGE_HEADER)
    return text, merged_table(runs.split(), out, root)[0]


def _heldout_note(curve: dict) -> str:
    """What a budget table's ``held-out trans err`` column is, and its constant predictor's level."""
    levels = curve.get("heldout_constant_trans_err_m") or {}
    if len(set(levels.values())) == 1:
        level = (
            f" (one constant position, the training targets' median, errs {next(iter(levels.values())):.3f} m there)"
        )
    elif levels:
        level = " (one constant position errs " + ", ".join(f"{e:.3f} m for {m}" for m, e in levels.items()) + " there)"
    else:
        level = ""
    return (
        " `held-out trans err`: the trainer's batch translation error of the same checkpoint on demos it never"
        " saw, recorded in the seen split's final-episode scenes, without augmentation"
        f" (`eval.probe.heldout`){level}: a batch error far below it is a policy that learned its training"
        " scenes, not the task."
    )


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


def _sources_note(curve: dict) -> str:
    """A merged curve's runs, each with its command and seconds (:func:`merge_curves`)."""
    parts = []
    for src in curve["sources"]:
        extra = [f"`{src['command']}`"] if src.get("command") else []
        extra += [f"{src['seconds']:,.0f} s"] if "seconds" in src else []
        parts.append(f"`{src['run']}` ({', '.join(src['methods'])}{': ' + ', '.join(extra) if extra else ''})")
    return (
        " Each method comes from its own run, its training seconds measured under that run's load: "
        + "; ".join(parts)
        + "."
    )


FAILURES_NOTE = (
    " Failed episodes by why, over every split (`eval.protocol.records.failure_category`; a curve has no"
    " oracle to compare with): `wrong object`, a keyframe at one of the task's other objects, is a failure"
    " to ground the instruction, not to locate."
)
"""What a budget table's ``failed episodes`` column counts (written under tables that have it)."""


def render(curve: dict) -> str:
    """``curve.md`` of ``curve.json``: the demo table where the curve is over demo counts, else the budget table."""
    return render_demo_curve(curve) if "demos" in curve else render_curve(curve)


def _pct(row: dict, split: str) -> str:
    """A row's success on ``split`` (%), ``-`` where its run had no such split (a merged curve)."""
    v = row["success"].get(split)
    return "-" if v is None else f"{v:.1f}"


def render_demo_curve(curve: dict) -> str:
    splits = curve["splits"]
    head = ["method", "demos", *[f"{s} (%)" for s in splits]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, rows in curve["methods"].items():
        for n, row in rows.items():
            lines.append("| " + " | ".join([m, n, *[_pct(row, s) for s in splits]]) + " |")
    lines += ["", f"{curve['env_id']}: the protocol at each demo count, one training seed.{_provenance(curve)}"]
    return "\n".join(lines) + "\n"


def _label_ticks(ax, values: list[int]) -> None:
    """A log axis ticked and labelled at ``values`` (the budgets or demo counts), without minor labels."""
    from matplotlib.ticker import NullFormatter

    ax.set_xticks(values)
    ax.set_xticklabels([f"{v:,}" for v in values], fontsize=7)
    ax.xaxis.set_minor_formatter(NullFormatter())


_KEY_ROW_IN = 0.22  # inches a row of the key below the panels takes


def _key(fig, methods: list[str], splits: list[str], extra: Sequence[str] = (), ncol: int = 3) -> None:
    """One key below every panel: a colour a method, then a line style a split (``seen`` solid with
    circles, ``unseen`` dashed with crosses) and the error panel's ``held out`` (dashed, open squares)
    and ``one constant position`` (dotted), so that a curve of many methods keeps its panels clear;
    then the layout: the figure grows by the key's height, so the panels keep theirs."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=f"C{i}", lw=3, label=m) for i, m in enumerate(methods)]
    styles = {"seen": dict(ls="-", marker="o"), "unseen": dict(ls="--", marker="x")}
    handles += [Line2D([], [], color="black", label=s, **styles.get(s, dict(ls="-."))) for s in splits]
    for e in extra:
        style = dict(ls="--", marker="s", mfc="none") if e == "held out" else dict(ls=":", color="grey")
        handles.append(Line2D([], [], **{"color": "black", **style}, label=e))
    key = _KEY_ROW_IN * math.ceil(len(handles) / ncol) + 0.15  # inches
    fig.set_figheight(fig.get_figheight() + key)
    fig.legend(handles=handles, loc="lower center", ncol=ncol, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, key / fig.get_figheight(), 1, 1))


def plot_demo_curve(curve: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.4))
    for i, (m, rows) in enumerate(curve["methods"].items()):
        ns = [int(n) for n in rows]
        for split, style in zip(curve["splits"], ("-o", "--x")):
            ys = [rows[str(n)]["success"].get(split, math.nan) for n in ns]
            ax.plot(ns, ys, style, color=f"C{i}", label=f"{m} {split}")
    ax.set_xscale("log")
    _label_ticks(ax, sorted({int(n) for rows in curve["methods"].values() for n in rows}))
    ax.set_xlabel("demos")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax.set_title(curve["env_id"])
    _key(fig, list(curve["methods"]), list(curve["splits"]))
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


def render_curve(curve: dict) -> str:
    """The curve as a markdown table: a row per method and budget."""
    splits = curve["splits"]
    head = ["method", "steps", *[f"{s} (%)" for s in splits], "train s", "batch trans err (m)", "batch rot acc"]
    held = any("heldout" in row for rows in curve["methods"].values() for row in rows.values())
    head += ["held-out trans err (m)"] if held else []
    why = any("failures" in row for rows in curve["methods"].values() for row in rows.values())
    head += ["failed episodes"] if why else []
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, rows in curve["methods"].items():
        for step, row in rows.items():
            b = row["batch"]
            cells = [m, step, *[_pct(row, s) for s in splits]]
            cells += [f"{b['time_s']:.0f}" if "time_s" in b else "-"]
            cells += [f"{b['trans_err_m']:.3f}" if "trans_err_m" in b else "-"]
            cells += [f"{b['rot_acc']:.2f}" if "rot_acc" in b else "-"]
            if held:
                cells += [f"{row['heldout']['trans_err_m']:.3f}" if "heldout" in row else "-"]
            if why:
                cells += [", ".join(f"{c} {n}" for c, n in (row.get("failures") or {}).items()) or "-"]
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        f"{curve['env_id']}: one training run a method, each budget's checkpoint on the final episodes."
        f"{_constant_note(curve)}{_heldout_note(curve) if held else ''}{FAILURES_NOTE if why else ''}"
        f"{_provenance(curve)}",
    ]
    return "\n".join(lines) + "\n"


def plot_curve(curve: dict, out: Path) -> Path:
    """``budget.png``: seen success against steps and against training seconds; batch error (and, where
    measured, held-out error) against steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    constants = curve.get("constant_trans_err_m") or {}
    held_any = any("heldout" in row for rows in curve["methods"].values() for row in rows.values())
    extra = ["held out"] * held_any + ["one constant position"] * bool(constants)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for i, (m, rows) in enumerate(curve["methods"].items()):
        colour = f"C{i}"  # one colour a method in every panel
        steps = [int(s) for s in rows]
        for split, style in zip(curve["splits"], ("-o", "--x")):
            ys = [rows[str(s)]["success"].get(split, math.nan) for s in steps]
            axes[0].plot(steps, ys, style, color=colour, label=f"{m} {split}")
            secs = [rows[str(s)]["batch"].get("time_s", math.nan) for s in steps]
            axes[1].plot(secs, ys, style, color=colour, label=f"{m} {split}")
        err = [rows[str(s)]["batch"].get("trans_err_m", math.nan) for s in steps]
        axes[2].plot(steps, err, "-o", color=colour, label=m)
        if any("heldout" in rows[str(s)] for s in steps):
            held = [rows[str(s)].get("heldout", {}).get("trans_err_m", math.nan) for s in steps]
            axes[2].plot(steps, held, "--s", color=colour, mfc="none", label=f"{m} held out")
        constant = constants.get(m)
        if constant is not None and len(set(constants.values())) > 1:
            axes[2].axhline(constant, color=colour, ls=":", lw=1, label=f"{m}: one constant position")
    if len(set(constants.values())) == 1:  # one level for every method: one line
        axes[2].axhline(next(iter(constants.values())), color="grey", ls=":", lw=1, label="one constant position")
    budgets = sorted({int(s) for rows in curve["methods"].values() for s in rows})
    for ax, xl in zip(axes, ("training steps", "training seconds", "training steps")):
        ax.set_xlabel(xl)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())  # the log axis's minor labels overlap
    for ax in (axes[0], axes[2]):
        _label_ticks(ax, budgets)
    axes[0].set_ylabel("success (%)")
    axes[1].set_ylabel("success (%)")
    axes[2].set_ylabel("translation error (m)")
    for ax in axes[:2]:
        ax.set_ylim(-2, 102)
    fig.suptitle(curve["env_id"])
    _key(fig, list(curve["methods"]), list(curve["splits"]), extra, ncol=6)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)


cli = command(main, "eval.curve")

if __name__ == "__main__":
    cli()
