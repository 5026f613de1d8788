"""``pointnext-ulip``: a frozen PointNeXt pretrained by ULIP (Xue et al. 2023) - registered, needs weights.

ULIP's PointNeXt checkpoints ship with no package and cannot be downloaded here.
Without ``--weights PATH`` (config ``model.pretrained_weights``) the method stops
with a one-line message. With a path it stops too, with a one-line message: ULIP's
checkpoints use the openpoints PointNeXt layout (and ULIP's own point sampling and
normalisation), and no mapping of that layout onto :mod:`sgr.nn.pointnext`'s
PointNeXt-S has been verified against a real checkpoint here, so loading one would
be guesswork. Random weights are never used under this name.
"""

from __future__ import annotations

import os

from sgr.config import PolicyConfig, PolicyInputs
from sgr.policies.base import KeyframePolicy
from sgr.policies.spec import WeightsUnavailable


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    path = inputs.pretrained_weights
    if not path:
        raise WeightsUnavailable("pointnext-ulip: model.pretrained_weights is not set; pass --weights PATH")
    if not os.path.isfile(path):
        raise WeightsUnavailable(f"pointnext-ulip: weights file {path} does not exist")
    raise WeightsUnavailable(
        f"pointnext-ulip: loading ULIP's openpoints-layout PointNeXt checkpoint {path} into "
        "sgr's PointNeXt-S is not supported (no verified key mapping)"
    )
