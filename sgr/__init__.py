"""SGR, the policy library: usable without the simulator (it imports none of ``maniskill_tasks``,
``demos`` or ``eval``; ``tests/test_layering.py`` checks it).

The commands: :mod:`~sgr.train` (the trainer; its options in :mod:`~sgr.train_args`),
:mod:`~sgr.predict`, :mod:`~sgr.bench` and :mod:`~sgr.cost`, :mod:`~sgr.doctor`. The run:
:mod:`~sgr.config` (typed, validated configuration) and :mod:`~sgr.checkpoint`. The folders:
:mod:`sgr.policies` (one folder a method, the shared :mod:`~sgr.policies.base`, the registry),
:mod:`sgr.nn` (PointNeXt, point ops, semantic branch, fusion, CNNs, frozen encoders),
:mod:`sgr.data` (keys, observations, point clouds, actions, datasets and caches) and
:mod:`sgr.utils` (what ``demos`` and ``eval`` share: interruption, paths, workers, threads).

Add a method: one folder ``sgr/policies/<name>/`` whose ``__init__.py`` declares ``METHOD``
(a :class:`~sgr.policies.spec.MethodSpec`). Add an encoder: one file
``sgr/nn/encoders/<name>.py`` with a ``FrozenEncoder`` subclass decorated ``@register_encoder``.
Both are discovered; nothing else is edited.
"""


def _discover_methods() -> None:
    """Fill :mod:`sgr.config`'s policy configuration registry: discover the policy folders."""
    from sgr.policies import method_names

    method_names()


from sgr.utils import providers as _providers  # noqa: E402  (after the docstring and the provider)

_providers.provide("methods", _discover_methods)
