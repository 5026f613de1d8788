"""``random``: the encoder interface with fixed random weights, for tests and benchmarks.

Three stride-2 3x3 convs (3 -> 16 -> 32 -> 32, ReLU) from a seeded generator,
so the dense map is 32 x (S/8) x (S/8); text is hashed character trigrams
(crc32 into 256 buckets) through a fixed random projection to 32 dimensions.
Deterministic across processes and machines.
"""

from __future__ import annotations

import zlib

import torch
import torch.nn as nn

from sgr.nn.encoders.base import FrozenEncoder, register_encoder

_BUCKETS = 256
_SEED = 1234


@register_encoder
class RandomEncoder(FrozenEncoder):
    name = "random"
    stride = 8
    MEAN = (0.5, 0.5, 0.5)
    STD = (0.25, 0.25, 0.25)
    dense_dim_plain = 32
    dense_dim_grounded = 32
    text_dim = 32
    text_projection = True

    def __init__(self, image_size: int = 64) -> None:
        super().__init__(image_size)
        g = torch.Generator().manual_seed(_SEED)
        self.convs = nn.Sequential(
            nn.Conv2d(3, 16, 3, 2, 1),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, 2, 1),
            nn.ReLU(),
            nn.Conv2d(32, 32, 3, 2, 1),
            nn.ReLU(),
        )
        with torch.no_grad():
            for p in self.convs.parameters():
                fan_in = p[0].numel() if p.dim() > 1 else 1
                std = (2.0 / fan_in) ** 0.5 if p.dim() > 1 else 0.05
                p.copy_(torch.randn(p.shape, generator=g) * std)
        self.register_buffer("text_proj", torch.randn(_BUCKETS, self.text_dim, generator=g) / _BUCKETS**0.5)

    def _dense(self, x: torch.Tensor, grounded: bool) -> torch.Tensor:
        return self.convs(x)

    def _text(self, texts: list[str]) -> torch.Tensor:
        counts = torch.zeros(len(texts), _BUCKETS)
        for i, t in enumerate(texts):
            s = f"  {t.lower()} "
            for j in range(len(s) - 2):
                counts[i, zlib.crc32(s[j : j + 3].encode()) % _BUCKETS] += 1
        return (counts @ self.text_proj).to(self.mean.device) + 1e-6
