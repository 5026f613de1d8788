"""``pointnext-lfs``: the geometric branch alone, learned from scratch, RGB as point features (PointNeXt-LfS).

SGR without its semantic branch (paper Table 5, "w/o semantic branch"): the same
PointNeXt-S on the same cropped, FPS-resampled points, with the point colours
embedded as input features (``pointnet.rgb_dim``, 64 when the config says 0) so it
sees the same RGB-D input, the same global max pool and the shared keyframe head.
With ``model.language`` it takes the instruction as SGR does: the projected sentence
embedding is a feature of every point (the paper's LfS scores 99.8% on ReachShape, so
it had the instruction). Batches need points only, plus the cached sentence embeddings
(``DS/text-<encoder>-<hash>.h5``) with language.
"""

from __future__ import annotations

from sgr.config import PointPolicyConfig, PolicyInputs
from sgr.policies.sgr.modeling_sgr import SGRPolicy, with_point_colours


def build(conf: PointPolicyConfig, inputs: PolicyInputs) -> SGRPolicy:
    """PointNeXt-S + colour features + head; ``encode`` gives (B, 512)."""
    return SGRPolicy(with_point_colours(conf), inputs, semantic=False)
