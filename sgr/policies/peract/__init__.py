"""``peract``: a PerAct-style voxel policy (Shridhar et al. 2022), single level (no coarse-to-fine).

The model: :mod:`sgr.policies.peract.modeling_peract`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.peract.configuration_peract import PerActConfig
from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.peract import modeling_peract

    return modeling_peract.build(conf, inputs)


METHOD = MethodSpec(
    name="peract",
    image_features=False,
    points=False,
    images=True,
    description="PerAct-style voxel grid + Perceiver, translation Q-map (single level)",
    build=build,
    config=PerActConfig,
)
