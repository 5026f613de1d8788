"""``budget.png`` and ``demos.png``: a curve's success against its budgets or demo counts (a budget
curve's also against training seconds, and its batch and held-out error against steps), on log
axes ticked at the curve's values, with one key below the panels.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence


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
