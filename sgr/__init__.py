"""SGR, the policy library: usable without the simulator (it imports none of ``maniskill_tasks``,
``demos`` or ``eval``; ``tests/test_layering.py`` checks it).

Modules, from the data to the trainer: :mod:`~sgr.keys` (every dataset, observation and batch
key), :mod:`~sgr.config` (typed, validated configuration), :mod:`~sgr.geometry` and
:mod:`~sgr.pointops` (back-projection, FPS, ball query), :mod:`~sgr.encoders` (frozen 2D
encoders), :mod:`~sgr.semantic`, :mod:`~sgr.geometric` (PointNeXt) with its fused kernel
:mod:`~sgr.grouped_mlp`, :mod:`~sgr.fusion`, :mod:`~sgr.action`, :mod:`~sgr.policy` (the shared
head and losses, SGR), :mod:`~sgr.locality` (SGRv2), :mod:`~sgr.baselines`, :mod:`~sgr.methods`
(the method registry), :mod:`~sgr.data` (files, caches, augmentation, dataset, synthetic data),
:mod:`~sgr.checkpoint`, :mod:`~sgr.identity` (run identity), :mod:`~sgr.train`,
:mod:`~sgr.bench` and :mod:`~sgr.cost`, :mod:`~sgr.threads` (cores shared by worker processes),
:mod:`~sgr.doctor`.

Add an encoder: one file ``sgr/encoders/<name>.py`` with a ``FrozenEncoder`` subclass decorated
``@register_encoder``. Add a method: one file ``sgr/baselines/<name>.py`` with a builder decorated
``@register_method("<name>", ...)``. Both packages are discovered; nothing else is edited.
"""
