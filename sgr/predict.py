"""Act on saved camera frames: ``python -m sgr.predict --checkpoint C --frames F.npz``.

    python -m sgr.predict --checkpoint runs/reach/checkpoints/step_00002000.pt --frames frames.npz \\
        [--depth-scale 0.001] [--instruction "reach the red ball"] [--device auto]

``F.npz`` holds one observation in the layout of :mod:`sgr.data.observation` (``np.savez``
takes the keys as written): for every camera ``<cam>`` the policy was trained with,
``obs/<cam>/rgb`` (H, W, 3) uint8, ``obs/<cam>/depth`` (H, W) metres (or integers with
``--depth-scale``, metres per unit), ``obs/<cam>/intrinsic_cv`` (3, 3) and
``obs/<cam>/extrinsic_cv`` (3, 4) or (4, 4) world -> camera; ``proprio`` (4,) and
``instruction`` (a string; ``--instruction`` gives or replaces it). Images of any size
are centre-cropped and resized to the trained camera, the intrinsics corrected.

Prints the keyframe action as one JSON object: ``pos`` (3, metres, world frame),
``quat`` (wxyz), ``open`` and ``ignore_collisions`` (0/1), and ``action``, the 9-vector
:class:`maniskill_tasks.keyframe.KeyframeActionWrapper` takes. Bad input (a file that is
not there, a missing camera, a wrong dtype, no intrinsics) is one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sgr.data import keys
from sgr.utils import interrupt
from sgr.utils.cli import finite_float


class FramesError(ValueError):
    """A frames file that cannot be read as an observation."""


def load_frames(path: str | Path, instruction: str | None = None) -> dict[str, Any]:
    """The observation saved in ``path`` (an ``.npz``): arrays as saved, ``instruction`` as a str
    (``instruction`` replaces the saved one). :class:`FramesError` for a file it cannot read."""
    path = Path(path)
    if not path.is_file():
        raise FramesError(f"--frames {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as f:
            obs = {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise FramesError(f"--frames {path}: not an .npz file of arrays ({e})") from e
    if instruction is not None:
        obs[keys.INSTRUCTION] = instruction
    elif keys.INSTRUCTION in obs:
        v = obs[keys.INSTRUCTION]
        if not (isinstance(v, np.ndarray) and v.dtype.kind == "U" and v.ndim == 0):
            raise FramesError(
                f"--frames {path}: 'instruction' must be a string (np.savez(..., instruction='...')), "
                f"got a {v.dtype} array of shape {v.shape}"
            )
        obs[keys.INSTRUCTION] = str(v)
    return obs


def action_json(a) -> dict[str, Any]:
    """A decoded :class:`~sgr.data.action.KeyframeAction` as plain JSON values."""
    pos = [float(v) for v in np.asarray(a.pos).reshape(3)]
    quat = [float(v) for v in np.asarray(a.quat).reshape(4)]
    opn, ign = int(np.asarray(a.open)), int(np.asarray(a.ignore_collisions))
    return {"pos": pos, "quat": quat, "open": opn, "ignore_collisions": ign, "action": [*pos, *quat, opn, ign]}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sgr.predict", description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="a checkpoint file (RUN/checkpoints/step_*.pt)")
    ap.add_argument("--frames", required=True, help="an .npz with one observation (see the module docstring)")
    ap.add_argument("--depth-scale", type=finite_float, default=None, help="metres per depth unit for integer depth")
    ap.add_argument("--instruction", default=None, help="the instruction (replaces the one in the file)")
    ap.add_argument("--device", default="auto", help="auto (cuda if available), cpu, cuda, cuda:N")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    import torch

    from sgr.checkpoint import CheckpointError, load_policy
    from sgr.data.observation import ObservationError
    from sgr.nn.encoders import EncoderUnavailable
    from sgr.utils.cli import UserError
    from sgr.utils.distributed import Dist, resolve_device

    try:
        device = resolve_device(a.device, Dist())
        obs = load_frames(a.frames, a.instruction)
        if not Path(a.checkpoint).is_file():
            raise FramesError(f"--checkpoint {a.checkpoint}: no such file")
        policy = load_policy(a.checkpoint, device=device)
        with torch.no_grad():
            action = policy.predict_action(obs, depth_scale=a.depth_scale)
    except (FramesError, UserError, ObservationError, CheckpointError, EncoderUnavailable) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(action_json(action)))
    return 0


cli = interrupt.command(main, "sgr.predict")

if __name__ == "__main__":
    cli()
