"""Running the curves: a budget curve (:func:`run_curve`: one training run a method, to the largest
budget with a checkpoint at each, each budget's checkpoint scored on the final episodes) and a
demo curve (:func:`run_demo_curve`: the protocol at each demo count). Each writes ``RUN/curve.json``,
``RUN/curve.md`` (:mod:`~eval.curve.tables`) and its plot (:mod:`~eval.curve.plots`).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from functools import reduce
from pathlib import Path

from eval.curve.errors import HELDOUT_DIR, _batch_error, _heldout_error, constant_error, heldout_constant_error
from eval.curve.plots import plot_curve, plot_demo_curve
from eval.curve.tables import render_curve, render_demo_curve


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
    them by them (:func:`~eval.curve.merge.method_label`)."""
    chosen = {k: v for k, v in train_options.items() if v is not None and not (k == "grounding" and v == "auto")}
    return {"train_options": chosen} if chosen else {}
