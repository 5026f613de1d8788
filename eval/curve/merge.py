"""Several runs' curves of one task in one table (``--merge RUN ... --out TABLE.md``): the merged
curve (:func:`merge_curves`; a method trained with other options, or another seed, is a row of its
own, :func:`method_label`), the table whose first line is its command (:func:`merged_table`) and
what that command writes today (:func:`regenerate_merged`, so a test can check a committed table).
"""

from __future__ import annotations

import json
from pathlib import Path

from eval.curve.tables import render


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
