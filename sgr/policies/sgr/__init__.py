"""SGR (Zhang et al., CoRL 2023): frozen 2D features lifted to the points, PointNeXt-S, fusion, keyframe head.

The model: :mod:`sgr.policies.sgr.modeling_sgr`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.sgr import modeling_sgr

    return modeling_sgr.build(conf, inputs)


METHOD = MethodSpec(
    name="sgr",
    description="SGR: frozen 2D features lifted to points + PointNeXt-S, fused at the 128-channel stage",
    build=build,
    semantic_branch=True,
)
