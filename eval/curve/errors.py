"""The errors a budget curve records beside its success, each in metres of translation: the
trainer's batch error at each budget (``metrics.jsonl``), the same checkpoint's error on demos it
never trained on (``RUN/heldout``, :func:`eval.probe.heldout`), and the error of predicting one
constant position, on training batches and on those held-out demos (the level of a policy that
learned nothing of where the target is).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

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
