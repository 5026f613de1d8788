"""``pointnext-lfs``: the geometric branch alone, learned from scratch, RGB as point features (PointNeXt-LfS).

The model: :mod:`sgr.policies.pointnext_lfs.modeling_pointnext_lfs`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.pointnext_lfs import modeling_pointnext_lfs

    return modeling_pointnext_lfs.build(conf, inputs)


METHOD = MethodSpec(
    name="pointnext-lfs",
    image_features=False,
    points=True,
    description="PointNeXt-S alone, learned from scratch, RGB as point features",
    build=build,
)
