"""Helpers shared by the SGR tests (a uniquely named module: tests/ has no packages)."""

from __future__ import annotations


def small_cfg(**data):
    """Smoke-sized run config with the random encoder (no weights needed) and the synthetic cameras."""
    from sgr.config import RunConfig, preset
    from sgr.data.synthetic import SYNTHETIC_CAMERAS

    cfg = preset("smoke")
    cfg.data.cameras = SYNTHETIC_CAMERAS  # the synthetic datasets' (the tests' data)
    cfg.model.encoder.name = "random"
    cfg.model.encoder.image_size = 64
    for k, v in data.items():
        setattr(cfg.data, k, v)
    return RunConfig.from_dict(cfg.to_dict())
