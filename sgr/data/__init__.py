"""Datasets of keyframe samples: files, caches, augmentation, the dataset and sampler, synthetic data.

A dataset directory ``DS`` holds ``samples.h5`` and ``meta.json`` (schema in
:mod:`sgr.data.keys`). Training reads two caches written beside them once:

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

Modules: :mod:`~sgr.data.keys` (every dataset, observation and batch key),
:mod:`~sgr.data.observation` (the observation contract of ``predict_action``),
:mod:`~sgr.data.pointcloud` (depth to points, crop, FPS resampling), :mod:`~sgr.data.action`
(the keyframe action and its encoding), :mod:`~sgr.data.files` (directory checks,
``dataset_info``), :mod:`~sgr.data.caches` (the two caches), :mod:`~sgr.data.augment` (SE(3)
perturbation), :mod:`~sgr.data.dataset` (``SGRDataset``, ``collate``, ``StepSampler``),
:mod:`~sgr.data.synthetic` (the ray-cast dataset writer and random batches). This package
imports none of them: import the module that defines a name.
"""
