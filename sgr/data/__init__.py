"""Datasets of keyframe samples: files, caches, augmentation, the dataset and sampler, synthetic data.

A dataset directory ``DS`` holds ``samples.h5`` and ``meta.json`` (schema in
:mod:`sgr.keys`). Training reads two caches written beside them once:

* ``DS/points-<hash>.h5``: for every sample, ``R`` resamplings of the cropped point
  cloud (``N`` points: world xyz, colour, source pixel) with the FPS and ball-query
  indices of every subsampling stage of the point network. Depends on the cameras,
  workspace bounds, N, R, the seed and those stages' sizes, radii and neighbours (so
  ``sgrv2`` and ``pointnext-lfs``, which differ only in a global stage, share one).
* ``DS/features-<encoder>-<hash>.h5``: the frozen encoder's dense maps of every
  camera image (float16) and the sentence embedding of every distinct instruction.
  Depends on the encoder, its weights, input size and grounding mode.

Both are written to a temporary name and renamed; they are rebuilt when their key
changes. A step then only reads, augments and gathers.

Augmentation (training): the SE(3) perturbation (translation +-0.125 m per axis, yaw
+-45 degrees in 5 degree steps about the keyframe position, as the official code) moves
points and action together and keeps
the FPS / ball-query indices valid (it is rigid); colour drop zeroes a sample's
colours; resampling picks one of the R cached FPS resamplings.

Modules: :mod:`~sgr.data.files` (directory checks, :func:`dataset_info`),
:mod:`~sgr.data.caches` (the two caches), :mod:`~sgr.data.augment` (SE(3) perturbation),
:mod:`~sgr.data.dataset` (:class:`SGRDataset`, :func:`collate`, :class:`StepSampler`),
:mod:`~sgr.data.synthetic` (the ray-cast dataset writer and random batches). Every public
name is importable from ``sgr.data`` itself.
"""

from __future__ import annotations

from sgr.data.augment import apply_se3, se3_perturbation
from sgr.data.caches import (
    CACHE_VERSION,
    build_feature_cache,
    build_point_cache,
    cache_fingerprint,
    ensure_caches,
    feature_cache_path,
    point_cache_path,
)
from sgr.data.dataset import SGRDataset, StepSampler, collate
from sgr.data.files import DatasetError, DatasetInfo, check_dataset_dir, dataset_info
from sgr.data.synthetic import SYNTHETIC_CAMERAS, synthetic_batch, with_synthetic_cameras, write_synthetic_dataset

__all__ = [
    "CACHE_VERSION",
    "SYNTHETIC_CAMERAS",
    "DatasetError",
    "DatasetInfo",
    "SGRDataset",
    "StepSampler",
    "apply_se3",
    "build_feature_cache",
    "build_point_cache",
    "cache_fingerprint",
    "check_dataset_dir",
    "collate",
    "dataset_info",
    "ensure_caches",
    "feature_cache_path",
    "point_cache_path",
    "se3_perturbation",
    "synthetic_batch",
    "with_synthetic_cameras",
    "write_synthetic_dataset",
]
