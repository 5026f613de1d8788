"""Registry of frozen 2D encoders for the semantic branch.

Every encoder is a :class:`~sgr.nn.encoders.base.FrozenEncoder`: a dense feature map
of the camera images and, where it has a language model, a sentence embedding.

========================  ==========================================  =====================  ===========
name                      dense map (at 256 x 256 input)              text embedding         text proj.
========================  ==========================================  =====================  ===========
``clip-rn50``             2048 x 8 x 8 (layer4); grounded: 1024 x     CLIP text, 1024         none (same
                          8 x 8 = c_proj(v_proj(x)) (MaskCLIP)                                space)
``effnet-lite0``          1280 x 8 x 8 (ImageNet EfficientNet-Lite0)  MiniLM-L6, 384          learned
``effnet-lite0-s16``      112 x 16 x 16 (the same, its stride-16      MiniLM-L6, 384          learned
                          stage; no head)
``random``                32 x 8 x 8, random frozen convs             hashed n-grams, 32     learned
========================  ==========================================  =====================  ===========

An encoder is one file here: a ``FrozenEncoder`` subclass decorated with
``@register_encoder`` (from :mod:`sgr.nn.encoders.base`); every module of the package is
imported, so nothing else needs an edit. ``build_encoder(name, ...)`` raises :class:`EncoderUnavailable` with a one-line
message when weights cannot be had (never a silent fallback).
"""

from __future__ import annotations

import importlib
import pkgutil

from sgr.nn.encoders import base as _base
from sgr.nn.encoders.base import EncoderUnavailable, FrozenEncoder, register_encoder


def encoder_names() -> tuple[str, ...]:
    return tuple(sorted(_base._REGISTRY))


def encoder_class(name: str) -> type[FrozenEncoder]:
    """The registered class: its dimensions and preprocessing without loading any weights."""
    if name not in _base._REGISTRY:
        raise ValueError(f"unknown encoder {name!r}; choose from {encoder_names()}")
    return _base._REGISTRY[name]


def build_encoder(name: str, image_size: int = 256, clip_weights: str | None = None) -> FrozenEncoder:
    """Instantiate a registered encoder (frozen, eval mode, on the CPU).

    Raises:
        EncoderUnavailable: the weights cannot be had (one-line message).
    """
    enc = encoder_class(name).create(image_size=image_size, clip_weights=clip_weights)
    enc.freeze()
    return enc


# every module of this package is imported, which registers its encoders: a new encoder is one new file
for _info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    if _info.name != "base":
        importlib.import_module(f"{__name__}.{_info.name}")

__all__ = [
    "EncoderUnavailable",
    "FrozenEncoder",
    "build_encoder",
    "encoder_class",
    "encoder_names",
    "register_encoder",
]
