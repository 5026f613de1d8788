"""``densefusion``: SGR whose frozen 2D encoder is replaced by a same-shaped CNN trained from scratch.

The paper's DenseFusion / SGR-LfS (Table 2, Table 5): the frozen, pretrained encoder
of the semantic branch becomes :class:`~sgr.nn.cnn.ScratchImageCNN`, a CNN
with random initial weights, trained end to end, whose dense map has the frozen
encoder's shape (``dense_dim`` channels at the encoder's stride of the
``encoder.image_size`` input: 1280 x 8 x 8 for ``effnet-lite0``). SGR's learned
semantic branch (grounding, 1x1 conv to C1, lifting to the points), the PointNeXt-S
geometric branch, the fusion and the head are unchanged. With language the sentence
embedding still comes from the frozen text encoder (the image side is what is
learned from scratch). Batches carry the raw camera images (``rgb (B, K, H, W, 3)``)
and the point cloud; no feature cache.
"""

from __future__ import annotations

from typing import Any, Mapping

import torch

from sgr.config import PointPolicyConfig, PolicyInputs
from sgr.data import keys
from sgr.nn.cnn import ScratchImageCNN
from sgr.nn.encoders import encoder_class
from sgr.policies.sgr.modeling_sgr import SGRPolicy


class DenseFusionPolicy(SGRPolicy):
    """SGR with a from-scratch image CNN in place of the frozen encoder; ``encode`` gives (B, 512)."""

    def __init__(self, conf: PointPolicyConfig, inputs: PolicyInputs) -> None:
        super().__init__(conf, inputs, semantic=True)
        m = inputs
        enc_cls = encoder_class(m.encoder.name)
        self.scratch = ScratchImageCNN(enc_cls.dense_dim(m.language), enc_cls.stride, m.encoder.image_size)

    def _image_features(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, K, C, h, w) learned maps of ``rgb (B, K, H, W, 3)`` and the (B, D) text embedding or None."""
        dev = self.centre.device
        rgb = batch[keys.B_RGB].to(dev)
        b, k = rgb.shape[:2]
        maps = self.scratch(rgb.reshape(b * k, *rgb.shape[2:]))
        return maps.view(b, k, *maps.shape[1:]), self._text_embedding(batch)


def build(conf: PointPolicyConfig, inputs: PolicyInputs) -> DenseFusionPolicy:
    return DenseFusionPolicy(conf, inputs)
