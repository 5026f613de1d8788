"""``pointnext-ulip``: a frozen PointNeXt pretrained by ULIP (Xue et al. 2023) - registered, needs weights.

ULIP's PointNeXt checkpoints ship with no package and cannot be downloaded here.
Without ``--weights PATH`` (config ``model.pretrained_weights``) the method stops
with a one-line message. With a path it stops too, with a one-line message: ULIP's
checkpoints use the openpoints PointNeXt layout (and ULIP's own point sampling and
normalisation), and no mapping of that layout onto :mod:`sgr.geometric`'s
PointNeXt-S has been verified against a real checkpoint here, so loading one would
be guesswork. Random weights are never used under this name.
"""

from __future__ import annotations

import os

from sgr.config import RunConfig
from sgr.methods import WeightsUnavailable, register_method
from sgr.policy import KeyframePolicy

MESSAGE = (
    "pointnext-ulip: the pretrained ULIP PointNeXt weights cannot be had here (no package ships them, "
    "no network); pass a local checkpoint with --weights PATH"
)


@register_method(
    "pointnext-ulip",
    image_features=False,
    points=True,
    weights=MESSAGE,
    description="ULIP-pretrained frozen PointNeXt (local weights: --weights PATH)",
)
def build(cfg: RunConfig) -> KeyframePolicy:
    path = cfg.model.pretrained_weights
    if not path:
        raise WeightsUnavailable(MESSAGE)
    if not os.path.isfile(path):
        raise WeightsUnavailable(f"pointnext-ulip: weights file {path} does not exist")
    raise WeightsUnavailable(
        f"pointnext-ulip: loading ULIP's openpoints-layout PointNeXt checkpoint {path} into "
        "sgr's PointNeXt-S is not supported (no verified key mapping)"
    )
