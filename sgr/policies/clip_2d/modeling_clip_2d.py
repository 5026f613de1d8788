"""``clip-2d``: a frozen 2D encoder on the RGB views, a separate 2D CNN on depth, fused, an MLP head.

The paper's CLIP baseline (Sec. 4.1, after Hu et al. 2022): per camera view, the frozen
encoder's dense map (the registry choice ``model.encoder.name``, ``effnet-lite0`` by
default, ``clip-rn50`` with CLIP weights; read from the feature cache) is averaged
over space and projected (C -> 256, ReLU); the view's depth image goes through
:class:`~sgr.nn.cnn.DepthCNN` (-> 128); the K view vectors, the embedded
proprioception (4 -> 32) and, with language, the projected sentence embedding
(D -> 128) are concatenated and fused by ``Linear -> 512, ReLU``; the shared keyframe
head follows. No point cloud and no 3D augmentation: batches carry the cached dense
maps plus the raw views (``depth``), not points.
"""

from __future__ import annotations

import abc
from typing import Any, Mapping

import torch
import torch.nn as nn

from sgr.config import PointPolicyConfig, PolicyInputs
from sgr.data import keys
from sgr.nn.cnn import DepthCNN
from sgr.nn.encoders import FrozenEncoder, encoder_class
from sgr.policies.base import KeyframePolicy, image_observation
from sgr.policies.sgr.modeling_sgr import SGRPolicy

#: Width of a view's projected RGB feature, of the fused vector, of the text projection.
RGB_PROJ_DIM = 256
FUSED_DIM = 512
TEXT_PROJ_DIM = 128


class TwoDPolicy(KeyframePolicy):
    """2D baseline: per-view RGB vector (from :meth:`view_features`) + depth CNN, fused, shared head.

    Args:
        conf: the method's settings (proprioception width, head). inputs: the shared fields.
        view_dim: C, size of a view's RGB vector.
        text_dim: D, sentence-embedding size (used with ``model.language``).
    """

    def __init__(self, conf: PointPolicyConfig, inputs: PolicyInputs, view_dim: int, text_dim: int) -> None:
        super().__init__(conf, inputs, FUSED_DIM)
        m = inputs
        k = len(inputs.cameras)
        self.rgb_proj = nn.Sequential(nn.Linear(view_dim, RGB_PROJ_DIM), nn.ReLU(inplace=True))
        self.depth_cnn = DepthCNN()
        self.proprio_emb = nn.Linear(keys.PROPRIO_DIM, conf.point_net().proprio_dim)
        self.text_proj = nn.Linear(text_dim, TEXT_PROJ_DIM) if m.language else None
        fused_in = k * (RGB_PROJ_DIM + self.depth_cnn.out_dim) + conf.point_net().proprio_dim
        fused_in += TEXT_PROJ_DIM if m.language else 0
        self.fuse = nn.Sequential(nn.Linear(fused_in, FUSED_DIM), nn.ReLU(inplace=True))

    @abc.abstractmethod
    def view_features(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """-> (B, K, view_dim) RGB vectors and the (B, D) sentence embedding (or None)."""

    def encode(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """The fused vector (B, 512) from the views' RGB vectors, ``depth (B, K, H, W)`` and ``proprio (B, 4)``."""
        dev = self.centre.device
        rgb_vec, text = self.view_features(batch)
        b, k = rgb_vec.shape[:2]
        depth = batch[keys.DEPTH].to(dev, torch.float32)
        d_vec = self.depth_cnn(depth.reshape(b * k, *depth.shape[2:])).view(b, k, -1)
        views = torch.cat([self.rgb_proj(rgb_vec), d_vec], -1).reshape(b, -1)
        parts = [
            views,
            self.proprio_emb(self.normalize_proprio(batch[keys.B_PROPRIO].to(dev, torch.float32))),
        ]
        if self.text_proj is not None:
            parts.append(self.text_proj(text))
        return self.fuse(torch.cat(parts, -1))

    def prepare_observation(self, obs: Mapping[str, Any]) -> tuple[dict[str, Any], bool]:
        return image_observation(obs, self.inputs.cameras)


class Clip2DPolicy(TwoDPolicy):
    """``clip-2d`` with the registry's frozen encoder; cached dense maps ``image_feats (B, K, C, h, w)``
    (or ``rgb`` through the encoder, built on first use) are averaged to (B, K, C)."""

    attach_encoder = SGRPolicy.attach_encoder
    _image_features = SGRPolicy._image_features
    _text_embedding = SGRPolicy._text_embedding

    def __init__(self, conf: PointPolicyConfig, inputs: PolicyInputs) -> None:
        m = inputs
        enc_cls = encoder_class(m.encoder.name)
        super().__init__(conf, inputs, enc_cls.dense_dim(m.language), enc_cls.text_dim)
        self.register_buffer("enc_mean", torch.tensor(enc_cls.MEAN, dtype=torch.float32))
        self.register_buffer("enc_std", torch.tensor(enc_cls.STD, dtype=torch.float32))
        self.register_buffer("enc_image_size", torch.tensor(m.encoder.image_size))
        self.encoder: FrozenEncoder | None = None

    def view_features(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor | None]:
        feats, text = self._image_features(batch)
        return feats.mean((3, 4)), text


def build(conf: PointPolicyConfig, inputs: PolicyInputs) -> Clip2DPolicy:
    return Clip2DPolicy(conf, inputs)
