"""``curve.md``: a curve as a markdown table, a row per method and budget (:func:`render_curve`) or per
method and demo count (:func:`render_demo_curve`), and the sentence under it: what its columns
measure (the constant predictor's level, the held-out error, the failed episodes) and the command
and seconds that made it (for a merged curve, each run's).
"""

from __future__ import annotations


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
    """The constant predictor's batch error (:func:`~eval.curve.errors.constant_error`), where the curve
    records it."""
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


def _sources_note(curve: dict) -> str:
    """A merged curve's runs, each with its command and seconds (:func:`~eval.curve.merge.merge_curves`)."""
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
