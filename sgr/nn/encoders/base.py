"""The frozen-encoder interface and the image preprocessing shared by cache builder and policy."""

from __future__ import annotations

import abc
import hashlib

import torch
import torch.nn as nn
import torch.nn.functional as F


class EncoderUnavailable(RuntimeError):
    """An encoder's weights cannot be loaded; the message is one line saying what to do."""


def preprocess_images(rgb: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, size: int) -> torch.Tensor:
    """Camera images -> encoder input.

    Args:
        rgb: (N, H, W, 3) uint8 (or float in [0, 255]).
        mean, std: (3,) per-channel statistics on the [0, 1] scale.
        size: output side; images are bilinearly resized to (size, size) (128 -> 256 in the paper).
    Returns:
        (N, 3, size, size) float32, normalised.
    """
    x = rgb.permute(0, 3, 1, 2).float() / 255.0
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)
    return (x - mean.view(1, 3, 1, 1).to(x)) / std.view(1, 3, 1, 1).to(x)


class FrozenEncoder(nn.Module, abc.ABC):
    """A pretrained (or fixed random) 2D encoder that is never trained.

    Subclasses set ``name``, ``dense_dim_plain``, ``dense_dim_grounded``, ``text_dim``,
    ``text_projection`` (True when the text embedding lives in another space than
    the image features and the policy must learn a projection), the ``mean``/``std``
    buffers, and implement :meth:`_dense` and :meth:`_text`.
    """

    name: str = ""
    dense_dim_plain: int = 0
    dense_dim_grounded: int = 0
    text_dim: int = 0
    text_projection: bool = True
    #: output stride of the dense map (input side / map side)
    stride: int = 32
    #: per-channel preprocessing on the [0, 1] scale
    MEAN: tuple[float, float, float] = (0.5, 0.5, 0.5)
    STD: tuple[float, float, float] = (0.5, 0.5, 0.5)

    @classmethod
    def create(cls, image_size: int, clip_weights: str | None = None) -> FrozenEncoder:
        """Build the encoder with its weights (subclasses taking a weights path override this)."""
        return cls(image_size=image_size)

    @classmethod
    def feature_hw(cls, image_size: int) -> tuple[int, int]:
        """(h, w) of the dense map for a square input of side ``image_size``."""
        side = -(-image_size // cls.stride)
        return side, side

    def __init__(self, image_size: int) -> None:
        super().__init__()
        self.image_size = int(image_size)
        self.register_buffer("mean", torch.tensor(self.MEAN, dtype=torch.float32))
        self.register_buffer("std", torch.tensor(self.STD, dtype=torch.float32))
        self._text_memo: dict[str, torch.Tensor] = {}

    # ------------------------------------------------------------------ interface
    @classmethod
    def dense_dim(cls, grounded: bool) -> int:
        """Channels of :meth:`dense`'s output."""
        return cls.dense_dim_grounded if grounded else cls.dense_dim_plain

    @torch.no_grad()
    def dense(self, rgb: torch.Tensor, grounded: bool = False) -> torch.Tensor:
        """Dense features of camera images.

        Args:
            rgb: (N, H, W, 3) uint8 camera images.
            grounded: features in the space the language grounding uses (CLIP: c_proj(v_proj(x))).
        Returns:
            (N, C, h, w) float32 with ``C = dense_dim(grounded)``.
        """
        x = preprocess_images(rgb.to(self.mean.device), self.mean, self.std, self.image_size)
        return self._dense(x, grounded).float()

    TEXT_MEMO_SIZE = 4096
    """sentence embeddings kept per encoder (the weights are frozen, so a sentence's embedding
    never changes; a rollout asks for the same instruction at every decision)"""

    @torch.no_grad()
    def encode_text(self, texts: list[str]) -> torch.Tensor:
        """Sentence embeddings: list of B strings -> (B, text_dim) float32, L2-normalised.

        Embeddings are memoised per sentence (``TEXT_MEMO_SIZE``, oldest dropped first);
        sentences not seen yet are encoded together in one call."""
        if not texts:
            return torch.zeros(0, self.text_dim)
        memo = self._text_memo
        new = [t for t in dict.fromkeys(texts) if t not in memo]
        if new:
            e = F.normalize(self._text(new).float(), dim=-1).cpu()
            for t, v in zip(new, e):
                memo[t] = v.clone()
            for t in list(memo)[: max(0, len(memo) - self.TEXT_MEMO_SIZE)]:
                del memo[t]
        return torch.stack([memo[t] for t in texts]).to(self.mean.device)

    @abc.abstractmethod
    def _dense(self, x: torch.Tensor, grounded: bool) -> torch.Tensor:
        """Normalised images (N, 3, S, S) -> (N, C, h, w)."""

    @abc.abstractmethod
    def _text(self, texts: list[str]) -> torch.Tensor:
        """B strings -> (B, text_dim) (normalised by the caller)."""

    # ------------------------------------------------------------------ frozen-ness
    def freeze(self) -> FrozenEncoder:
        for p in self.parameters():
            p.requires_grad_(False)
        return super().train(False)

    def train(self, mode: bool = True) -> FrozenEncoder:  # noqa: ARG002 - always eval (BN statistics fixed)
        return super().train(False)

    def fingerprint(self) -> str:
        """Short checksum of the bytes of every weight and buffer (cache keys, checkpoint checks).

        Exact bytes, not sums: a float sum depends on how many threads reduce it, so a
        pool worker with one torch thread would disagree with the process that trained."""
        h = hashlib.sha1(self.name.encode())
        h.update(str(self.image_size).encode())
        for k, v in sorted(self.state_dict().items()):
            t = v.detach().cpu().contiguous()
            h.update(f"{k}:{tuple(t.shape)}:{t.dtype}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        return h.hexdigest()[:16]


_REGISTRY: dict[str, type[FrozenEncoder]] = {}


def register_encoder(cls: type[FrozenEncoder]) -> type[FrozenEncoder]:
    """Class decorator registering a :class:`FrozenEncoder` subclass under its ``name``."""
    if not cls.name or cls.name in _REGISTRY:
        raise ValueError(f"encoder name {cls.name!r} is empty or registered twice")
    _REGISTRY[cls.name] = cls
    return cls
