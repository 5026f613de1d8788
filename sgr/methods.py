"""Method registry: every ``--method`` of ``sgr.train`` and ``sgr.bench``.

A method is a builder ``RunConfig -> KeyframePolicy`` decorated with :func:`register_method`,
which records a :class:`MethodSpec` (the builder plus what its batches need from the data
pipeline). All methods share the dataset, caches, augmentation, action encoding, head,
losses, trainer and benchmark.

Where methods live: the paper's two beside their policies (``sgr`` in :mod:`sgr.policy`,
``sgrv2`` in :mod:`sgr.locality`) and every module of ``sgr/baselines/``, which is
discovered (``pkgutil``) the first time a name is looked up. **A new method is one new
file** ``sgr/baselines/<name>.py``::

    from sgr.methods import register_method
    from sgr.policy import SGRPolicy

    @register_method("my-method", description="one line for --help")
    def build(cfg):
        return SGRPolicy(cfg, semantic=False)

This module imports no other module of the library at run time, so any module may import
it without a cycle; names are checked when something is built or looked up
(:func:`get_method` raises ``ValueError`` naming the choices), not when a config is made,
so validating a configuration imports no model.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from sgr.config import RunConfig
    from sgr.policy import KeyframePolicy

Builder = Callable[["RunConfig"], "KeyframePolicy"]


@dataclass(frozen=True)
class MethodSpec:
    """One trainable method.

    Attributes:
        name: the CLI id.
        build: ``RunConfig -> KeyframePolicy``.
        image_features: batches carry the frozen encoder's cached dense maps (``image_feats``)
            and, with language, sentence embeddings (``text_emb``).
        points: batches carry the cropped, resampled point cloud and its FPS / ball-query plan.
        images: batches carry the raw camera images and depths (``rgb``, ``depth``) and camera
            parameters, for methods that consume 2D views or voxelise themselves.
        description: one line for ``--help``.
        weights: for methods built on pretrained weights that no package ships (``r3m``,
            ``pointnext-ulip``): the one-line message given when ``model.pretrained_weights``
            is not set; '' for methods that need none.
    """

    name: str
    build: Builder
    image_features: bool = True
    points: bool = True
    images: bool = False
    description: str = ""
    weights: str = ""


class WeightsUnavailable(RuntimeError):
    """A method's pretrained weights are missing or unusable; the message is one line."""


#: Modules that define methods besides the discovered package (the paper's SGR and SGRv2).
CORE_MODULES: tuple[str, ...] = ("sgr.policy", "sgr.locality")
#: Packages whose every module is imported to find methods (one file a method).
METHOD_PACKAGES: tuple[str, ...] = ("sgr.baselines",)

_REGISTRY: dict[str, MethodSpec] = {}
_DISCOVERED = False


def register_method(
    name: str,
    *,
    image_features: bool = True,
    points: bool = True,
    images: bool = False,
    description: str = "",
    weights: str = "",
) -> Callable[[Builder], Builder]:
    """Decorator registering a builder ``RunConfig -> KeyframePolicy`` as method ``name``
    (the keyword arguments are :class:`MethodSpec`'s fields); returns the builder unchanged."""

    def decorate(build: Builder) -> Builder:
        if not name or name in _REGISTRY:
            raise ValueError(f"method name {name!r} is empty or registered twice")
        _REGISTRY[name] = MethodSpec(name, build, image_features, points, images, description, weights)
        return build

    return decorate


class MethodImportError(ImportError):
    """A module that defines methods failed to import; the message names it."""


def _discover() -> None:
    """Import every module that defines methods. Discovery counts as done only when all of them
    imported: one that fails raises :class:`MethodImportError` now and on every later lookup,
    instead of leaving a registry without its methods."""
    global _DISCOVERED
    if _DISCOVERED:
        return
    names = list(CORE_MODULES)
    for pkg_name in METHOD_PACKAGES:
        pkg = importlib.import_module(pkg_name)
        names += [f"{pkg_name}.{i.name}" for i in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name)]
    for mod in names:
        try:
            importlib.import_module(mod)
        except Exception as e:
            raise MethodImportError(f"method module {mod} failed to import: {type(e).__name__}: {e}") from e
    _DISCOVERED = True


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
    """Instantiate ``cfg.model.method`` (``ValueError`` for an unknown name)."""
    return get_method(cfg.model.method).build(cfg)
