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

Its parts: :mod:`~eval.curve.run` (running a budget or demo curve, :func:`budget_preset`),
:mod:`~eval.curve.errors` (batch, held-out and constant-predictor errors), :mod:`~eval.curve.merge`
(``--merge``: several runs in one table), :mod:`~eval.curve.tables` (``curve.md``),
:mod:`~eval.curve.plots` (``budget.png``, ``demos.png``) and :mod:`~eval.curve.cli`.
"""

from eval.curve.cli import cli, main
from eval.curve.errors import BATCH_WINDOW, HELDOUT_DIR, constant_error, heldout_constant_error
from eval.curve.merge import MERGE_HEADER, curve_seed, merge_curves, merged_table, method_label, regenerate_merged
from eval.curve.plots import plot_curve, plot_demo_curve
from eval.curve.run import budget_preset, run_curve, run_demo_curve
from eval.curve.tables import FAILURES_NOTE, render, render_curve, render_demo_curve

__all__ = [
    "BATCH_WINDOW",
    "FAILURES_NOTE",
    "HELDOUT_DIR",
    "MERGE_HEADER",
    "budget_preset",
    "cli",
    "constant_error",
    "curve_seed",
    "heldout_constant_error",
    "main",
    "merge_curves",
    "merged_table",
    "method_label",
    "plot_curve",
    "plot_demo_curve",
    "regenerate_merged",
    "render",
    "render_curve",
    "render_demo_curve",
    "run_curve",
    "run_demo_curve",
]
