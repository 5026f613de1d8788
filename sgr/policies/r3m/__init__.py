"""``r3m``: the 2D baseline of :mod:`sgr.policies.clip_2d` with R3M's frozen ResNet-50 on the RGB views.

The model: :mod:`sgr.policies.r3m.modeling_r3m`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy

WEIGHTS = (
    "r3m: the pretrained R3M ResNet-50 weights cannot be had here (no package ships them, no network); "
    "copy R3M's model.pt to this machine and pass --weights PATH"
)
"""what the method says when ``--weights`` is not given"""


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.r3m import modeling_r3m

    return modeling_r3m.build(conf, inputs)


METHOD = MethodSpec(
    name="r3m",
    image_features=False,
    points=False,
    images=True,
    weights=WEIGHTS,
    description="as clip-2d with R3M's frozen ResNet-50 (local weights: --weights PATH)",
    build=build,
)
