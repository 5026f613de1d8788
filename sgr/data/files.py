"""Dataset directories: the checks of ``DS/samples.h5`` and ``DS/meta.json`` and what the trainer
reads of a dataset without loading it (schema in :mod:`sgr.data.keys`)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from sgr.data import keys


class DatasetError(RuntimeError):
    """A dataset is missing or malformed; the message is one line."""


def check_dataset_dir(path: str | os.PathLike) -> Path:
    """The dataset directory as a Path, or :class:`DatasetError` naming what is missing."""
    p = Path(path)
    if not p.is_dir():
        raise DatasetError(f"dataset directory {p} does not exist")
    if not (p / keys.SAMPLES_FILE).is_file():
        raise DatasetError(f"dataset {p} has no {keys.SAMPLES_FILE}")
    if not (p / keys.META_FILE).is_file():
        raise DatasetError(f"dataset {p} has no {keys.META_FILE}")
    try:
        with h5py.File(p / keys.SAMPLES_FILE, "r") as f:
            if keys.ACTION_POS not in f:
                raise DatasetError(f"dataset {p}/{keys.SAMPLES_FILE} has no {keys.ACTION_POS}")
    except OSError as e:
        raise DatasetError(f"dataset {p}/{keys.SAMPLES_FILE} cannot be read: {e}") from e
    return p


def read_strings(ds: h5py.Dataset) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in ds[()]]


@dataclass
class DatasetInfo:
    """What the trainer needs to know about one dataset without loading it."""

    path: Path
    num_samples: int
    cameras: list[str]
    camera_size: tuple[int, int]
    env_id: str
    distinct_instructions: int
    target_attributes: int
    """Distinct non-empty target attributes (``target_attribute``): more than one in a generalization
    dataset (ReachTarget's colours, ReachShape's shapes), one in a household task's (``"phone"``)."""
    workspace_bounds: tuple[float, ...] | None = None
    """``meta.json``'s optional ``workspace_bounds`` (x0, y0, z0, x1, y1, z1)."""
    has_ground_pos: bool = False
    """Every sample records the instructed object's position (``grounding/pos``; tasks that define
    ``instructed_position()``), which trains SGRv2's grounding attention."""
    relational: bool = False
    """``meta.json``'s ``relational``: the instruction names what the action is relative to
    (the task's ``RELATIONAL``)."""


def dataset_info(path: str | os.PathLike) -> DatasetInfo:
    p = check_dataset_dir(path)
    with h5py.File(p / keys.SAMPLES_FILE, "r") as f:
        n = int(f[keys.ACTION_POS].shape[0])
        cams = [c.decode() if isinstance(c, bytes) else str(c) for c in f.attrs.get(keys.ATTR_CAMERAS, [])]
        size = tuple(int(v) for v in f.attrs.get(keys.ATTR_CAMERA_SIZE, (0, 0)))
        env_id = str(f.attrs.get(keys.ATTR_ENV_ID, ""))
        instr = read_strings(f[keys.INSTRUCTION]) if keys.INSTRUCTION in f else [""]
        attrs = read_strings(f[keys.TARGET_ATTRIBUTE]) if keys.TARGET_ATTRIBUTE in f else []
        ground = keys.GROUND_POS in f and bool(np.isfinite(f[keys.GROUND_POS][()]).all())
    meta = read_meta(p, samples=n)
    wb = meta.get("workspace_bounds")
    return DatasetInfo(
        p,
        n,
        cams,
        (size[0], size[-1]) if size else (0, 0),
        env_id,
        len(set(instr)),
        len({a.strip() for a in attrs} - {""}),
        tuple(float(v) for v in wb) if wb else None,
        ground,
        bool(meta.get("relational", False)),
    )


def read_meta(path: str | os.PathLike, samples: int | None = None) -> dict:
    """A dataset's ``meta.json``, checked against its schema (``docs/datasets.md``): an object whose
    ``samples`` (when given) is the count ``samples.h5`` holds, ``workspace_bounds`` six finite
    numbers (low corner, then high), ``relational`` a boolean, ``cameras`` a list of names.
    :class:`DatasetError` with one line naming the field and the fix otherwise."""
    import math

    p = Path(path)
    where = f"dataset {p}/{keys.META_FILE}"
    try:
        meta = json.loads((p / keys.META_FILE).read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"{where} is not valid JSON: {e}") from e
    if not isinstance(meta, dict):
        raise DatasetError(
            f"{where} is a JSON {type(meta).__name__}, not an object; rebuild the dataset with demos.build_dataset"
        )
    n = meta.get("samples")
    if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 0):
        raise DatasetError(f"{where}: samples must be a count, got {n!r}")
    if n is not None and samples is not None and n != samples:
        raise DatasetError(
            f"{where} says {n} samples where {keys.SAMPLES_FILE} holds {samples}; the two files are of "
            "different builds: rebuild the dataset with demos.build_dataset"
        )
    wb = meta.get("workspace_bounds")
    if wb is not None:
        ok = (
            isinstance(wb, list)
            and len(wb) == 6
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in wb)
        )
        if not ok or not all(wb[i] < wb[i + 3] for i in range(3)):
            raise DatasetError(f"{where}: workspace_bounds must be 6 finite numbers (X0 Y0 Z0 X1 Y1 Z1), got {wb!r}")
    if "relational" in meta and not isinstance(meta["relational"], bool):
        raise DatasetError(f"{where}: relational must be true or false, got {meta['relational']!r}")
    cams = meta.get("cameras")
    if cams is not None and not (isinstance(cams, list) and all(isinstance(c, str) for c in cams)):
        raise DatasetError(f"{where}: cameras must be a list of camera names, got {cams!r}")
    return meta
