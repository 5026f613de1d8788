"""Semantic branch: frozen dense features -> grounding -> C1 channels -> point-wise features.

Input are the frozen encoder's dense maps ``(B, K, C, h, w)`` (computed once per
sample and cached with the dataset, see :mod:`sgr.data`) and, with language, the
sentence embedding ``(B, D)``. The learned part:

1. grounding (Appendix B.1): a score map ``f_align = <t, x> (B, K, 1, h, w)``
   between the L2-normalised text embedding ``t`` (projected by a learned linear
   layer where the encoder's text lives in another space, e.g. MiniLM vs
   EfficientNet) and the L2-normalised feature ``x`` at every location,
   concatenated with the features: ``M = [f_align, x]``;
2. a 1x1 conv to ``C1`` channels with ReLU (official SGR ``downsample_layer``);
3. bilinear upsampling to the camera image size and lifting to the points by
   their source pixels.

Steps 2 and 3 are evaluated in the cheap order: the conv runs on the low-resolution
map, and only the pixels that carry points are interpolated (exactly what
``F.interpolate(..., size=(H, W), mode="bilinear", align_corners=False)`` followed
by indexing would give; see ``tests/sgr/test_sgr_semantic.py``).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def bilinear_lift(maps: torch.Tensor, pixels: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """Sample low-resolution maps at point pixels as if upsampled to the image size.

    Args:
        maps: (B, K, C, h, w) per-camera feature maps.
        pixels: (B, M, 3) int64 (camera, row, col) in an image of size ``image_hw``.
        image_hw: (H, W) of the camera images.
    Returns:
        (B, C, M) features, equal to ``F.interpolate(maps[b, k], (H, W), "bilinear",
        align_corners=False)[:, row, col]`` for every point.
    """
    b, k, c, h, w = maps.shape
    big_h, big_w = image_hw
    cam, row, col = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    dt = maps.dtype

    def src(coord: torch.Tensor, small: int, big: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s = ((coord.to(dt) + 0.5) * (small / big) - 0.5).clamp_min(0)
        i0 = s.floor().long().clamp(max=small - 1)
        i1 = (i0 + 1).clamp(max=small - 1)
        return i0, i1, s - i0.to(dt)

    y0, y1, ly = src(row, h, big_h)
    x0, x1, lx = src(col, w, big_w)
    base = cam * (h * w)
    per_cam = maps.permute(0, 2, 1, 3, 4).reshape(b, c, k * h * w)

    def tap(yy: torch.Tensor, xx: torch.Tensor) -> torch.Tensor:
        # (B, C, M): the map of camera `cam` at (yy, xx)
        idx = base + yy * w + xx
        return torch.gather(per_cam, 2, idx.unsqueeze(1).expand(-1, c, -1))

    out = (
        tap(y0, x0) * ((1 - ly) * (1 - lx)).unsqueeze(1)
        + tap(y0, x1) * ((1 - ly) * lx).unsqueeze(1)
        + tap(y1, x0) * (ly * (1 - lx)).unsqueeze(1)
        + tap(y1, x1) * (ly * lx).unsqueeze(1)
    )
    return out


class SemanticBranch(nn.Module):
    """Learned part of the semantic branch.

    Args:
        dense_dim: C, channels of the frozen dense maps.
        text_dim: D, size of the sentence embedding.
        out_dim: C1, channels of the point-wise semantic features.
        language: use the grounding score map (else features only).
        text_projection: learn a linear map D -> C for the score (False: D == C, same space, e.g. CLIP).
        feat_drop: in training, the probability that one sample's maps are all zeros after the 1x1 conv
            and ReLU (the official SGR's ``feat_drop``), so the rest of the network cannot rely on them alone;
            draws from torch's generator, none in eval mode.
    """

    def __init__(
        self,
        dense_dim: int,
        text_dim: int,
        out_dim: int,
        language: bool,
        text_projection: bool,
        feat_drop: float = 0.0,
    ) -> None:
        super().__init__()
        if not 0.0 <= feat_drop <= 1.0:
            raise ValueError(f"feat_drop must be a probability in [0, 1], got {feat_drop!r}")
        self.language = language
        self.dense_dim = dense_dim
        self.feat_drop = float(feat_drop)
        if language and not text_projection and text_dim != dense_dim:
            raise ValueError(f"text_dim {text_dim} != dense_dim {dense_dim} needs text_projection=True")
        self.text_proj = nn.Linear(text_dim, dense_dim) if (language and text_projection) else None
        self.reduce = nn.Conv2d(dense_dim + (1 if language else 0), out_dim, 1)

    def score_map(self, image_feats: torch.Tensor, text_emb: torch.Tensor) -> torch.Tensor:
        """Grounding score. image_feats (B, K, C, h, w), text_emb (B, D) -> (B, K, 1, h, w) in [-1, 1]."""
        t = self.text_proj(text_emb) if self.text_proj is not None else text_emb
        t = F.normalize(t, dim=-1)
        x = F.normalize(image_feats, dim=2)
        return torch.einsum("bkchw,bc->bkhw", x, t).unsqueeze(2)

    def feature_maps(self, image_feats: torch.Tensor, text_emb: torch.Tensor | None) -> torch.Tensor:
        """(B, K, C, h, w) [+ (B, D)] -> (B, K, C1, h, w) after grounding, 1x1 conv and ReLU (and, in
        training, the feature drop)."""
        b, k, c, h, w = image_feats.shape
        if c != self.dense_dim:
            raise ValueError(f"image features have {c} channels, the semantic branch expects {self.dense_dim}")
        x = image_feats
        if self.language:
            if text_emb is None:
                raise ValueError("language=True needs a text embedding in the batch")
            x = torch.cat([self.score_map(image_feats, text_emb), x], 2)
        y = F.relu(self.reduce(x.reshape(b * k, -1, h, w))).view(b, k, -1, h, w)
        if self.training and self.feat_drop > 0:
            keep = torch.rand(b, device=y.device) >= self.feat_drop  # one draw a sample, all K cameras
            y = y * keep.to(y.dtype).view(b, 1, 1, 1, 1)
        return y

    def forward(
        self,
        image_feats: torch.Tensor,
        text_emb: torch.Tensor | None,
        pixels: torch.Tensor,
        image_hw: tuple[int, int],
    ) -> torch.Tensor:
        """Point-wise semantic features.

        Args:
            image_feats: (B, K, C, h, w) frozen dense maps. text_emb: (B, D) or None.
            pixels: (B, M, 3) int64 source pixel of every point. image_hw: (H, W).
        Returns:
            (B, C1, M).
        """
        return bilinear_lift(self.feature_maps(image_feats, text_emb), pixels, image_hw)
