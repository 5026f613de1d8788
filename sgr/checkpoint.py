"""Training checkpoints: save, read safely, find the newest readable one, rebuild a policy.

A checkpoint ``RUN/checkpoints/step_XXXXXXXX.pt`` holds tensors and plain data only: the
configuration as a JSON-able dict, the policy's and optimizer's state, the scheduler's
state and the RNG states (numpy's as a tensor). It is read with
``torch.load(weights_only=True)``, so a file whose unpickling would construct arbitrary
objects or call functions is refused instead of run. Checkpoints written before numpy's
RNG state was stored as a tensor hold a numpy array; the three numpy globals that rebuild
an array (data, no code) are allowed for them.

Files are written to a temporary name in the same directory and renamed, so a
checkpoint is either complete or absent; a truncated or unreadable file (a full disk, a
copy cut short) is named and skipped by :func:`newest_readable` in favour of the
previous one.
"""

from __future__ import annotations

import os
import random
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from sgr.utils.safe_load import refuses_a_global

if TYPE_CHECKING:
    from sgr.config import RunConfig
    from sgr.policies.base import KeyframePolicy

CKPT_DIR = "checkpoints"
CKPT_RE = re.compile(r"^step_(\d{8})\.pt$")
CKPT_FORMAT = 2
"""2: numpy's RNG state as a tensor (1: as a numpy array)."""


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used; the message is one line naming the file."""


def _legacy_numpy_globals() -> list[Any]:
    """What rebuilds the numpy array of a format-1 checkpoint's RNG state (numpy 1.x and 2.x names)."""
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct
    return [_reconstruct, np.ndarray, np.dtype, type(np.dtype(np.uint32))]


def checkpoint_paths(run: str | os.PathLike) -> list[tuple[int, Path]]:
    """``[(step, path)]`` of ``run``'s checkpoints, by step (names only; see :func:`newest_readable`)."""
    d = Path(run) / CKPT_DIR
    if not d.is_dir():
        return []
    found = [(int(mt.group(1)), p) for p in d.iterdir() if (mt := CKPT_RE.match(p.name))]
    return sorted(found)


def rng_state() -> dict[str, Any]:
    """Every RNG the trainer uses, as tensors and plain data."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.uint32).astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "gauss": float(gauss),
        },
        "python": random.getstate(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(rng: dict[str, Any]) -> None:
    """Restore :func:`rng_state` (or a format-1 checkpoint's)."""
    torch.set_rng_state(rng["torch"])
    npy = rng["numpy"]
    if isinstance(npy, dict):
        npy = (npy["kind"], npy["keys"].numpy().astype(np.uint32), npy["pos"], npy["has_gauss"], npy["gauss"])
    np.random.set_state(npy)
    py = rng["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if rng.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])


def save_checkpoint(
    run: str | os.PathLike,
    step: int,
    cfg: RunConfig,
    policy: KeyframePolicy,
    opt: torch.optim.Optimizer,
    sched: Any,
) -> Path:
    """Write ``RUN/checkpoints/step_<step>.pt`` atomically; returns its path."""
    d = Path(run) / CKPT_DIR
    d.mkdir(parents=True, exist_ok=True)
    state = {
        "format": CKPT_FORMAT,
        "step": step,
        "config": cfg.to_dict(),
        "model": policy.checkpoint_state(),
        "sentences": policy.sentence_state(),
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "rng": rng_state(),
    }
    final = d / f"step_{step:08d}.pt"
    tmp = d / f".step_{step:08d}.pt.tmp-{os.getpid()}"
    try:
        torch.save(state, tmp)
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
    return final


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint's contents, read with ``weights_only=True``. Raises :class:`CheckpointError` (one line)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with torch.serialization.safe_globals(_legacy_numpy_globals()):
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - every failure is reported as one line naming the file
        text = str(e)
        if refuses_a_global(text):
            raise CheckpointError(
                f"checkpoint {path} holds objects other than tensors and plain data; refusing to "
                "unpickle it (it could run code)"
            ) from e
        first = text.strip().splitlines()[0] if text.strip() else type(e).__name__
        raise CheckpointError(f"checkpoint {path} is unreadable (truncated or not a checkpoint): {first}") from e
    if not isinstance(state, dict) or not {"step", "config", "model"} <= set(state):
        raise CheckpointError(f"checkpoint {path} is not an sgr.train checkpoint (no step/config/model)")
    return state


def newest_readable(run: str | os.PathLike, *, warn=None) -> tuple[int, Path, dict[str, Any]] | None:
    """The newest checkpoint of ``run`` that reads; each unreadable newer one is reported through
    ``warn`` (default: a line on stderr) and skipped. None when there is none."""
    warn = warn or (lambda msg: print(msg, file=sys.stderr))
    for step, path in reversed(checkpoint_paths(run)):
        try:
            return step, path, read_checkpoint(path)
        except CheckpointError as e:
            warn(f"warning: skipping {e}")
    return None


def load_policy(
    path: str | os.PathLike,
    device: str | torch.device = "cpu",
    precision: str | None = None,
    compile: bool = False,
) -> KeyframePolicy:
    """A trained policy from a checkpoint file (eval mode), ready for ``predict_action``; it acts in
    ``precision`` (``fp32``, ``bf16``, ``fp16``; default: the run's ``train.precision``), its
    weights float32 whatever it trained in; ``compile``: its encoder under ``torch.compile``
    (:mod:`sgr.nn.compiled`). Raises :class:`CheckpointError` for a file that cannot be used."""
    from sgr.config import RunConfig
    from sgr.policies import build_policy, get_method

    state = read_checkpoint(path)
    try:
        cfg = RunConfig.from_stored(state["config"])
        get_method(cfg.model.method)
    except ValueError as e:
        raise CheckpointError(f"checkpoint {path}: its configuration does not validate: {e}") from e
    policy = build_policy(cfg)
    weights = state["model"]
    if not isinstance(weights, dict):
        raise CheckpointError(
            f"checkpoint {path}: its 'model' entry is not a state dict; use a checkpoint of sgr.train"
        )
    try:
        policy.load_checkpoint_state(weights)
    except (RuntimeError, ValueError) as e:  # another method's weights, missing or unexpected keys, other shapes
        first = str(e).strip().splitlines()
        detail = " ".join(ln.strip() for ln in first[:2])[:300]
        raise CheckpointError(
            f"checkpoint {path}: its weights do not fit a {cfg.model.method} policy built from its own "
            f"configuration ({detail}); the file is damaged or was edited: use another checkpoint"
        ) from None
    policy.load_sentence_state(state.get("sentences"))
    bad = [
        k for k, v in weights.items() if torch.is_tensor(v) and v.is_floating_point() and not torch.isfinite(v).all()
    ]
    if bad:
        raise CheckpointError(
            f"checkpoint {path}: {len(bad)} weight tensor(s) hold NaN or inf (first {bad[0]}): the run diverged "
            "before this save; use an earlier checkpoint"
        )
    if precision is not None:
        from sgr.nn.precision import autocast_dtype

        autocast_dtype(precision)  # ValueError naming the choices
        policy.precision = precision
    policy = policy.to(device).eval()
    if compile:
        from sgr.nn.compiled import compile_encoder

        compile_encoder(policy, "load_policy")
    return policy


__all__ = [
    "CKPT_DIR",
    "CKPT_FORMAT",
    "CheckpointError",
    "checkpoint_paths",
    "load_policy",
    "newest_readable",
    "read_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]
