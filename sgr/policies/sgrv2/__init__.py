"""SGRv2 (Zhang et al., CoRL 2024): the SGR representation with an encoder-decoder and the locality head.

The model: :mod:`sgr.policies.sgrv2.modeling_sgrv2`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.sgrv2.configuration_sgrv2 import SGRv2Config
from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.sgrv2 import modeling_sgrv2

    return modeling_sgrv2.build(conf, inputs)


METHOD = MethodSpec(
    name="sgrv2",
    description="SGRv2: SGR's representation decoded to every point, locality head (per-point offsets, "
    "softmax point weights, dense supervision)",
    build=build,
    config=SGRv2Config,
    semantic_branch=True,
)
