"""Fusion network: semantic point features joined to the geometric branch, then the remaining stages.

The semantic features of the points that survive the geometric branch's FPS
subsampling up to ``fuse_stage`` (the 128-channel stage of PointNeXt-S) are
looked up through the same FPS indices (their source pixels are carried along),
concatenated channel-wise with the geometric features, and the remaining set
abstractions and the global max pool give the SGR vector (official
``resnet_fusion_type='concat'``, ``resnet_pos=3`` with CLIP layer 5).
"""

from __future__ import annotations

from typing import Protocol

import torch
import torch.nn as nn

from sgr.nn import pointops
from sgr.nn.config import PointNetConfig
from sgr.nn.pointnext import PointNeXtEncoder


class PointSemantics(Protocol):
    """Anything that gives point-wise features from their source pixels (the SGR semantic branch,
    or a from-scratch CNN for the DenseFusion baseline)."""

    def __call__(
        self,
        image_feats: torch.Tensor,
        text_emb: torch.Tensor | None,
        pixels: torch.Tensor,
        image_hw: tuple[int, int],
    ) -> torch.Tensor:
        """-> (B, C1, M) features of the M points whose pixels are given (B, M, 3)."""


class SGRFusion(nn.Module):
    """Geometric branch + semantic branch + fusion stages -> (B, out_dim).

    Args:
        cfg: point network configuration (``fuse_stage`` picks where semantics join).
        in_channels: channels of the per-point input features.
        semantic: the point-semantics module, or None for a purely geometric encoder.
        semantic_dim: C1, channels ``semantic`` returns.
    """

    def __init__(self, cfg: PointNetConfig, in_channels: int, semantic: nn.Module | None, semantic_dim: int) -> None:
        super().__init__()
        self.fuse_stage = cfg.fuse_stage
        self.semantic = semantic
        extra = {cfg.fuse_stage: semantic_dim} if semantic is not None else {}
        self.encoder = PointNeXtEncoder(cfg, in_channels, extra)
        self.out_dim = self.encoder.out_dim

    def forward(
        self,
        p: torch.Tensor,
        f: torch.Tensor,
        plan: dict[str, torch.Tensor],
        pixels: torch.Tensor,
        image_feats: torch.Tensor | None,
        text_emb: torch.Tensor | None,
        image_hw: tuple[int, int],
    ) -> torch.Tensor:
        """The SGR vector.

        Args:
            p: (B, N, 3) normalised positions. f: (B, C_in, N) point features.
            plan: FPS / ball-query indices (:func:`sgr.nn.pointnext.build_plan`).
            pixels: (B, N, 3) int64 source pixel (camera, row, col) of every point.
            image_feats: (B, K, C, h, w) frozen dense maps (or None without semantics).
            text_emb: (B, D) or None. image_hw: (H, W) camera image size.
        Returns:
            (B, out_dim).
        """
        return self.encoder(p, f, plan, self._hook(pixels, image_feats, text_emb, image_hw))

    def stages(
        self,
        p: torch.Tensor,
        f: torch.Tensor,
        plan: dict[str, torch.Tensor],
        pixels: torch.Tensor,
        image_feats: torch.Tensor | None,
        text_emb: torch.Tensor | None,
        image_hw: tuple[int, int],
    ) -> list:
        """As :meth:`forward`, but every stage's ``(p_s, f_s)`` (channels-last), for a decoder."""
        return self.encoder.forward_stages(p, f, plan, self._hook(pixels, image_feats, text_emb, image_hw))

    def _hook(self, pixels, image_feats, text_emb, image_hw):
        if self.semantic is None:
            return None

        def hook(stage: int, p_s: torch.Tensor, f_s: torch.Tensor, chain: list[torch.Tensor]) -> torch.Tensor | None:
            if stage != self.fuse_stage:
                return None
            pix = pixels
            for fps in chain:  # the same subsampling the geometric branch applied
                pix = pointops.gather_points(pix, fps)
            return self.semantic(image_feats, text_emb, pix, image_hw).transpose(1, 2)

        return hook
