"""``sgr-rgb-points``: SGR with RGB added to the geometric branch's points (paper Table 5 ablation).

The model: :mod:`sgr.policies.sgr_rgb_points.modeling_sgr_rgb_points`."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sgr.policies.spec import MethodSpec

if TYPE_CHECKING:
    from sgr.config import PolicyConfig, PolicyInputs
    from sgr.policies.base import KeyframePolicy


def build(conf: PolicyConfig, inputs: PolicyInputs) -> KeyframePolicy:
    from sgr.policies.sgr_rgb_points import modeling_sgr_rgb_points

    return modeling_sgr_rgb_points.build(conf, inputs)


METHOD = MethodSpec(
    name="sgr-rgb-points",
    description="SGR with RGB added to the geometric branch's points (ablation)",
    build=build,
    semantic_branch=True,
)
