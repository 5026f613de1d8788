"""``clip-2d``: a frozen 2D encoder on the RGB views, a separate 2D CNN on depth, fused, an MLP head.

The model: :mod:`sgr.policies.clip_2d.modeling_clip_2d`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.clip_2d import modeling_clip_2d

    return modeling_clip_2d.build(conf, inputs)


METHOD = MethodSpec(
    name="clip-2d",
    image_features=True,
    points=False,
    images=True,
    description="frozen 2D encoder on the RGB views + 2D CNN on depth, fused, MLP head",
    build=build,
)
