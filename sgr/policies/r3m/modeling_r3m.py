"""``r3m``: the 2D baseline of :mod:`sgr.policies.clip_2d` with R3M's frozen ResNet-50 on the RGB views.

R3M (Nair et al. 2022) weights ship with no package and cannot be downloaded here,
so the method needs a local copy of R3M's ``model.pt`` (``--weights PATH``, config
``model.pretrained_weights``); without one it stops with a one-line message and
never falls back to other weights. The checkpoint is R3M's own format: a dict
whose ``"r3m"`` entry is the state dict of the R3M module, the ResNet-50 trunk under
``module.convnet.`` (torchvision layout, ``fc`` removed); the language-reward
parts are ignored. As in R3M, images are scaled to [0, 1], resized to 224 x 224 and
ImageNet-normalised; the 2048-d pooled vector of each view is the view's RGB
vector. The trunk is frozen (eval mode, no gradient), rebuilt from the path on
load and checked against the fingerprint of the weights training used.
"""

from __future__ import annotations

import hashlib
import os
from typing import Any, Mapping

import torch
import torch.nn as nn
import torch.nn.functional as F

from sgr.config import PointPolicyConfig, PolicyInputs
from sgr.data import keys
from sgr.policies.clip_2d.modeling_clip_2d import TwoDPolicy
from sgr.policies.spec import WeightsUnavailable

R3M_SIZE = 224
R3M_DIM = 2048
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
TRUNK_PREFIX = "convnet."


class FrozenTrunk(nn.Module):
    """A frozen torchvision ResNet-50 without ``fc``; always in eval mode."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        for p in self.net.parameters():
            p.requires_grad_(False)
        super().train(False)

    def train(self, mode: bool = True) -> FrozenTrunk:  # noqa: ARG002 - BN statistics stay fixed
        return super().train(False)

    def fingerprint(self) -> str:
        h = hashlib.sha1(b"r3m")
        for k, v in sorted(self.net.state_dict().items()):
            t = v.detach().float().cpu()
            h.update(f"{k}:{tuple(t.shape)}:{float(t.sum()):.6e}:{float(t.abs().sum()):.6e}".encode())
        return h.hexdigest()[:16]


def load_r3m_trunk(path: str) -> FrozenTrunk:
    """R3M's ResNet-50 from its ``model.pt``. Raises :class:`WeightsUnavailable` (one line) when unusable."""
    if not os.path.isfile(path):
        raise WeightsUnavailable(f"r3m: weights file {path} does not exist")
    try:
        import torchvision

        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - reported as one line
        from sgr.utils.safe_load import refuses_a_global

        if refuses_a_global(str(e)):
            raise WeightsUnavailable(
                f"r3m: {path} holds objects other than tensors and plain data; refusing to "
                "unpickle it (it could run code); save its 'r3m' state dict alone"
            ) from e
        raise WeightsUnavailable(
            f"r3m: cannot read {path}: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
        ) from e
    sd = state.get("r3m", state) if isinstance(state, dict) else None
    if not isinstance(sd, dict):
        raise WeightsUnavailable(f"r3m: {path} is not an R3M checkpoint (expected a dict with an 'r3m' state dict)")
    trunk = {k.split(TRUNK_PREFIX, 1)[1]: v for k, v in sd.items() if TRUNK_PREFIX in k}
    net = torchvision.models.resnet50(weights=None)
    net.fc = nn.Identity()
    missing, unexpected = net.load_state_dict(trunk, strict=False)
    if missing or unexpected:
        raise WeightsUnavailable(
            f"r3m: {path} has no R3M ResNet-50 trunk ({len(missing)} missing, "
            f"{len(unexpected)} unexpected keys under '{TRUNK_PREFIX}')"
        )
    return FrozenTrunk(net)


class R3MPolicy(TwoDPolicy):
    """``r3m``: frozen R3M ResNet-50 per view (B, K, 2048) + depth CNN, fused, shared head."""

    def __init__(self, conf: PointPolicyConfig, inputs: PolicyInputs) -> None:
        from sgr.nn.encoders import encoder_class

        path = inputs.pretrained_weights
        if not path:
            raise WeightsUnavailable("r3m: model.pretrained_weights is not set; pass --weights PATH")
        text_dim = encoder_class(inputs.encoder.name).text_dim
        super().__init__(conf, inputs, R3M_DIM, text_dim)
        self.encoder = load_r3m_trunk(path)
        fp = self.encoder.fingerprint().encode()
        self.register_buffer("r3m_fingerprint", torch.tensor(list(fp), dtype=torch.uint8))
        self.register_buffer("r3m_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("r3m_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
        self._text: dict[str, Any] = {}  # frozen text encoder, built on first use (not a submodule)

    def load_checkpoint_state(self, state: Mapping[str, torch.Tensor]) -> None:
        """As the base class, and refuse a checkpoint trained with other R3M weights."""
        mine = self.encoder.fingerprint()
        super().load_checkpoint_state(state)
        theirs = bytes(self.r3m_fingerprint.tolist()).decode()
        if theirs != mine:
            raise ValueError(
                f"r3m weights at {self.inputs.pretrained_weights} (fingerprint {mine}) differ from "
                f"the ones the policy was trained with ({theirs})"
            )

    def view_features(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor | None]:
        dev = self.centre.device
        rgb = batch[keys.B_RGB].to(dev)  # (B, K, H, W, 3) uint8
        b, k = rgb.shape[:2]
        with torch.no_grad():
            x = rgb.reshape(b * k, *rgb.shape[2:]).permute(0, 3, 1, 2).float() / 255.0
            x = F.interpolate(x, size=(R3M_SIZE, R3M_SIZE), mode="bilinear", align_corners=False)
            v = self.encoder.net((x - self.r3m_mean) / self.r3m_std)
        text = None
        if self.inputs.language:
            text = batch.get(keys.B_TEXT_EMB)
            if text is None:

                def encode(texts: list[str]) -> torch.Tensor:
                    if "enc" not in self._text:
                        from sgr.nn.encoders import build_encoder

                        e = self.inputs.encoder
                        self._text["enc"] = build_encoder(e.name, e.image_size, e.clip_weights)
                    return self._text["enc"].encode_text(texts)

                text = self.sentence_embeddings(batch[keys.B_INSTRUCTION], encode)
            text = text.to(dev, torch.float32)
        return v.view(b, k, -1), text


def build(conf: PointPolicyConfig, inputs: PolicyInputs) -> R3MPolicy:
    return R3MPolicy(conf, inputs)
