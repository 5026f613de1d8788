"""Method registry: every ``--method`` of ``sgr.train`` and ``sgr.bench``.

A method is a :class:`MethodSpec`: a builder ``RunConfig -> KeyframePolicy`` plus
what its batches need from the data pipeline. All methods share the dataset,
caches, augmentation, action encoding, head, losses, trainer and benchmark;
adding one is registering a spec (baselines live in ``sgr/baselines/`` and
register themselves when that package is imported, which :func:`method_names`
does when it exists).
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from sgr.config import RunConfig
    from sgr.policy import KeyframePolicy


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
    build: Callable[[RunConfig], KeyframePolicy]
    image_features: bool = True
    points: bool = True
    images: bool = False
    description: str = ""
    weights: str = ""


class WeightsUnavailable(RuntimeError):
    """A method's pretrained weights are missing or unusable; the message is one line."""


def check_weights(cfg: RunConfig) -> None:
    """Raise :class:`WeightsUnavailable` (one line) when ``cfg``'s method needs weights it was not given."""
    spec = get_method(cfg.model.method)
    if spec.weights and not cfg.model.pretrained_weights:
        raise WeightsUnavailable(spec.weights)


_REGISTRY: dict[str, MethodSpec] = {}
_DISCOVERED = False


def register_method(spec: MethodSpec) -> MethodSpec:
    if spec.name in _REGISTRY:
        raise ValueError(f"method {spec.name!r} registered twice")
    _REGISTRY[spec.name] = spec
    return spec


def _discover() -> None:
    global _DISCOVERED
    if _DISCOVERED:
        return
    _DISCOVERED = True
    if importlib.util.find_spec("sgr.baselines") is not None:
        importlib.import_module("sgr.baselines")


def method_names() -> tuple[str, ...]:
    _discover()
    return tuple(sorted(_REGISTRY))


def get_method(name: str) -> MethodSpec:
    _discover()
    if name not in _REGISTRY:
        raise ValueError(f"unknown method {name!r}; choose from {method_names()}")
    return _REGISTRY[name]


def build_policy(cfg: RunConfig) -> KeyframePolicy:
    """Instantiate ``cfg.model.method``."""
    return get_method(cfg.model.method).build(cfg)


def _build_sgr(cfg: RunConfig) -> KeyframePolicy:
    from sgr.policy import SGRPolicy

    return SGRPolicy(cfg, semantic=True)


register_method(
    MethodSpec(
        name="sgr",
        build=_build_sgr,
        description="SGR: frozen 2D features lifted to points + PointNeXt-S, fused at the 128-channel stage",
    )
)


def _build_sgrv2(cfg: RunConfig) -> KeyframePolicy:
    from sgr.locality import SGRv2Policy

    return SGRv2Policy(cfg)


register_method(
    MethodSpec(
        name="sgrv2",
        build=_build_sgrv2,
        description="SGRv2: SGR's representation decoded to every point, locality head (per-point offsets, "
        "softmax point weights, dense supervision)",
    )
)
