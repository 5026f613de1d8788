"""The policies, one folder each, and the method registry: every ``--method`` of ``sgr.train``.

A policy is a folder ``sgr/policies/<name>/``: its ``__init__.py`` declares ``METHOD``, a
:class:`~sgr.policies.spec.MethodSpec` (the CLI name, a builder ``(conf, inputs) -> KeyframePolicy``,
what its batches need from the data pipeline); ``modeling_<name>.py`` holds the model and, where
the method has its own settings, ``configuration_<name>.py`` their dataclass (a
:class:`~sgr.config.PolicyConfig`, named by ``METHOD.config``: ``model.policy`` of its runs). All methods share
the dataset, caches, augmentation, action encoding, head, losses, trainer and benchmark
(:mod:`sgr.policies.base` holds the shared :class:`~sgr.policies.base.KeyframePolicy`).

**A new method is one new folder** and nothing else edited: every sub-package of the packages
in :data:`POLICY_PACKAGES` (``sgr.policies``, and those named, comma-separated, in the
environment variable ``SGR_POLICY_PACKAGES``: your own package of policies) that declares
``METHOD`` is a method. This module imports none of them until a name is looked up, and a
folder's ``__init__`` imports its model only when the method is built, so listing the methods
or validating a configuration imports no model. A folder that fails to import makes every
lookup raise :class:`MethodImportError` naming it, rather than leave a registry without it.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec, WeightsUnavailable

if TYPE_CHECKING:
    from sgr.config import RunConfig
    from sgr.policies.base import KeyframePolicy

POLICY_PACKAGES: tuple[str, ...] = ("sgr.policies",)
"""Packages whose every sub-package with a ``METHOD`` is a method (plus ``$SGR_POLICY_PACKAGES``)."""
ENV = "SGR_POLICY_PACKAGES"

_REGISTRY: dict[str, MethodSpec] = {}
_FOUND_IN: tuple[str, ...] | None = None


class MethodImportError(ImportError):
    """A policy folder failed to import or declares no usable ``METHOD``; the message names it."""


def policy_packages() -> tuple[str, ...]:
    """:data:`POLICY_PACKAGES` and the packages ``$SGR_POLICY_PACKAGES`` names, in that order."""
    extra = [p.strip() for p in os.environ.get(ENV, "").split(",") if p.strip()]
    return tuple(dict.fromkeys([*POLICY_PACKAGES, *extra]))


def _discover() -> None:
    """Import every policy folder of :func:`policy_packages` (again when that list changes)."""
    global _FOUND_IN
    packages = policy_packages()
    if _FOUND_IN == packages:
        return
    found: dict[str, MethodSpec] = {}
    for pkg_name in packages:
        try:
            pkg = importlib.import_module(pkg_name)
        except Exception as e:
            raise MethodImportError(f"policy package {pkg_name} failed to import: {type(e).__name__}: {e}") from e
        for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
            if not info.ispkg:
                continue  # base.py, spec.py: shared modules, not policies
            mod_name = f"{pkg_name}.{info.name}"
            try:
                spec = getattr(importlib.import_module(mod_name), "METHOD", None)
            except Exception as e:
                raise MethodImportError(f"policy {mod_name} failed to import: {type(e).__name__}: {e}") from e
            if spec is None:
                continue  # a folder of shared pieces
            if not isinstance(spec, MethodSpec):
                raise MethodImportError(f"policy {mod_name}: METHOD is a {type(spec).__name__}, not a MethodSpec")
            if spec.name in found:
                raise MethodImportError(f"policy {mod_name}: method name {spec.name!r} is declared twice")
            found[spec.name] = spec
    from sgr.config import PointPolicyConfig, register_policy_config

    for name, spec in found.items():  # what sgr.config reads model.policy as (sgr.utils.providers)
        register_policy_config(name, spec.config or PointPolicyConfig)
    _REGISTRY.clear()
    _REGISTRY.update(found)
    _FOUND_IN = packages


def method_names() -> tuple[str, ...]:
    _discover()
    return tuple(sorted(_REGISTRY))


def get_method(name: str) -> MethodSpec:
    """The spec of method ``name``; ``ValueError`` naming the registered ones when there is none."""
    _discover()
    if name not in _REGISTRY:
        raise ValueError(f"unknown method {name!r}; choose from {method_names()}")
    return _REGISTRY[name]


def check_weights(cfg: RunConfig) -> None:
    """Raise :class:`WeightsUnavailable` (one line) when ``cfg``'s method needs weights it was not given."""
    spec = get_method(cfg.model.method)
    if spec.weights and not cfg.model.pretrained_weights:
        raise WeightsUnavailable(spec.weights)


def build_policy(cfg: RunConfig) -> KeyframePolicy:
    """Instantiate ``cfg.model.method`` from its own settings and the shared fields
    (``build(cfg.model.policy, PolicyInputs.of(cfg))``; ``ValueError`` for an unknown name,
    :class:`WeightsUnavailable` for missing weights). The policy's ``cfg`` is the run it was built
    from (what a checkpoint stores); the model itself reads only its ``conf`` and ``inputs``."""
    from sgr.config import PolicyInputs

    check_weights(cfg)
    policy = get_method(cfg.model.method).build(cfg.model.policy, PolicyInputs.of(cfg))
    policy.cfg = cfg
    return policy


__all__ = [
    "ENV",
    "POLICY_PACKAGES",
    "MethodImportError",
    "MethodSpec",
    "WeightsUnavailable",
    "build_policy",
    "check_weights",
    "get_method",
    "method_names",
    "policy_packages",
]
