"""From-scratch 2D CNNs of the image baselines: a depth CNN and an image CNN shaped like a frozen encoder."""

from __future__ import annotations

import math

import torch
import torch.nn as nn

#: Depth (metres) mapped to 1 by the depth CNNs' input scaling; larger depths are clamped.
MAX_DEPTH_M = 3.0


def conv_bn_relu(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class DepthCNN(nn.Module):
    """The separate 2D CNN on depth of the 2D baselines (Hu et al. 2022 fusion, as SGR's CLIP/R3M baselines).

    Four stride-2 3x3 conv-BN-ReLU layers (1 -> w -> 2w -> 4w -> 8w) and a global average.

    Args:
        width: w. Output: 8w channels.
    """

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        chans = [1, width, 2 * width, 4 * width, 8 * width]
        self.net = nn.Sequential(*[conv_bn_relu(chans[i], chans[i + 1], 2) for i in range(4)])
        self.out_dim = chans[-1]

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        """depth (N, H, W) metres (0 = no return) -> (N, 8w)."""
        x = (depth.clamp(0, MAX_DEPTH_M) / MAX_DEPTH_M).unsqueeze(1) * 2 - 1
        return self.net(x).mean((2, 3))


class ScratchImageCNN(nn.Module):
    """A 2D CNN trained from scratch whose dense map has a frozen encoder's shape (DenseFusion / SGR-LfS).

    Images are resized to ``image_size`` like the frozen encoder's input; ``log2(stride)``
    stride-2 conv-BN-ReLU layers (widths 32, 64, ... capped at 512) and a 1x1 conv to
    ``out_channels`` give a ``(out_channels, image_size / stride, ...)`` map, the shape of
    the encoder's map, so the rest of SGR's semantic branch is unchanged.

    Args:
        out_channels: C of the encoder's dense map. stride: its output stride (a power of 2).
        image_size: side of the resized input.
    """

    def __init__(self, out_channels: int, stride: int, image_size: int) -> None:
        super().__init__()
        n = int(round(math.log2(stride)))
        if 2**n != stride or n < 1:
            raise ValueError(f"scratch CNN needs a power-of-two stride >= 2, got {stride!r}")
        self.image_size = int(image_size)
        chans = [3] + [min(32 * 2**i, 512) for i in range(n)]
        self.body = nn.Sequential(*[conv_bn_relu(chans[i], chans[i + 1], 2) for i in range(n)])
        self.proj = nn.Conv2d(chans[-1], out_channels, 1)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        """rgb (N, H, W, 3) uint8 -> (N, out_channels, image_size / stride, image_size / stride)."""
        x = rgb.permute(0, 3, 1, 2).float() / 127.5 - 1.0
        if x.shape[-2:] != (self.image_size, self.image_size):
            x = nn.functional.interpolate(
                x, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False
            )
        return torch.relu(self.proj(self.body(x)))
