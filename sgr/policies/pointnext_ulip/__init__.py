"""``pointnext-ulip``: a frozen PointNeXt pretrained by ULIP (Xue et al. 2023) - registered, needs weights.

The model: :mod:`sgr.policies.pointnext_ulip.modeling_pointnext_ulip`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy

WEIGHTS = (
    "pointnext-ulip: the pretrained ULIP PointNeXt weights cannot be had here (no package ships them, "
    "no network); pass a local checkpoint with --weights PATH"
)
"""what the method says when ``--weights`` is not given"""


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.pointnext_ulip import modeling_pointnext_ulip

    return modeling_pointnext_ulip.build(conf, inputs)


METHOD = MethodSpec(
    name="pointnext-ulip",
    image_features=False,
    points=True,
    weights=WEIGHTS,
    description="ULIP-pretrained frozen PointNeXt (local weights: --weights PATH)",
    build=build,
)
