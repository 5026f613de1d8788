"""``sgr-rgb-points``: SGR with RGB added to the geometric branch's points (paper Table 5 ablation).

The full SGR policy (frozen 2D features lifted to the points, PointNeXt-S, fusion at
the 128-channel stage) whose geometric branch also embeds every point's colour
(``pointnet.rgb_dim`` channels, 64 when the config says 0). Everything else - caches,
augmentation (colour drop included), head, losses - is SGR's.
"""

from __future__ import annotations

from sgr.config import PointPolicyConfig, PolicyInputs
from sgr.policies.sgr.modeling_sgr import SGRPolicy, with_point_colours


def build(conf: PointPolicyConfig, inputs: PolicyInputs) -> SGRPolicy:
    """SGR with colour point features; ``encode`` gives (B, 512)."""
    return SGRPolicy(with_point_colours(conf), inputs, semantic=True)
