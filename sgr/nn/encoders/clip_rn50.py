"""``clip-rn50``: CLIP ResNet-50 (open-clip-torch) with the MaskCLIP-style grounding of SGR Appendix B.1.

Plain dense features are the 2048-channel ``layer4`` map (8 x 8 at 256 x 256
input). Grounded features apply the attention pool's value projection and then
its output projection as 1x1 convolutions (``C_l(C_v(X))``, 1024 channels, the
CLIP joint space), initialised from - in fact equal to - those frozen weights;
the policy then scores them against the CLIP text embedding.

Weights: ``clip_weights=PATH`` (an open_clip state dict - e.g.
``open_clip_pytorch_model.bin`` of ``timm/resnet50_clip.openai`` - or OpenAI's
TorchScript ``RN50.pt``), else open_clip's ``pretrained="openai"`` download.
Without either, :class:`EncoderUnavailable` says so in one line.
"""

from __future__ import annotations

import os
from typing import Any

import torch
import torch.nn.functional as F

from sgr.nn.encoders.base import EncoderUnavailable, FrozenEncoder, register_encoder

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
#: OpenAI's CLIP uses QuickGELU in the text tower.
OPEN_CLIP_NAME = "RN50-quickgelu"
_FIX = "pass --clip-weights PATH to a local CLIP RN50 checkpoint (OpenAI RN50.pt or open_clip state dict)"


def _load_state_dict(path: str) -> dict[str, torch.Tensor]:
    try:
        obj: Any = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as first:  # noqa: BLE001 - maybe a TorchScript archive (OpenAI's RN50.pt)
        try:
            obj = torch.jit.load(path, map_location="cpu").state_dict()
        except Exception:  # noqa: BLE001 - reported as one line
            raise ValueError(
                f"neither a state dict torch.load reads with weights_only=True nor a TorchScript archive "
                f"({type(first).__name__})"
            ) from None
    if isinstance(obj, dict) and "state_dict" in obj:
        obj = obj["state_dict"]
    if not isinstance(obj, dict):
        raise ValueError(f"unexpected checkpoint content {type(obj).__name__}")
    sd = {k.removeprefix("module."): v for k, v in obj.items()}
    for k in ("input_resolution", "context_length", "vocab_size"):
        sd.pop(k, None)
    return sd


def load_open_clip_rn50(clip_weights: str | None) -> Any:
    """The open_clip RN50 model with OpenAI weights, or :class:`EncoderUnavailable`."""
    if clip_weights is not None and not os.path.isfile(clip_weights):
        raise EncoderUnavailable(f"clip-rn50: checkpoint {clip_weights} does not exist; fix: {_FIX}")
    try:
        import open_clip
    except ImportError as e:
        raise EncoderUnavailable("clip-rn50: open-clip-torch is not installed (pip install -e .)") from e
    if clip_weights is not None:
        model = open_clip.create_model(OPEN_CLIP_NAME, pretrained=None)
        try:
            model.load_state_dict(_load_state_dict(clip_weights), strict=True)
        except Exception as e:  # noqa: BLE001 - reported as one line
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise EncoderUnavailable(f"clip-rn50: cannot load {clip_weights}: {first[:200]}; fix: {_FIX}") from e
        return model
    try:
        return open_clip.create_model(OPEN_CLIP_NAME, pretrained="openai")
    except Exception as e:  # noqa: BLE001 - reported as one line
        raise EncoderUnavailable(
            f"clip-rn50: pretrained='openai' weights could not be downloaded (offline?); fix: {_FIX}"
        ) from e


@register_encoder
class ClipRN50(FrozenEncoder):
    name = "clip-rn50"
    stride = 32
    MEAN = CLIP_MEAN
    STD = CLIP_STD
    dense_dim_plain = 2048
    dense_dim_grounded = 1024
    text_dim = 1024
    text_projection = False

    def __init__(self, image_size: int = 256, clip_weights: str | None = None) -> None:
        super().__init__(image_size)
        model = load_open_clip_rn50(clip_weights)
        import open_clip

        self.visual = model.visual
        pool = self.visual.attnpool
        # C_v and C_l of Appendix B.1: 1x1 convs carrying attnpool's v_proj and c_proj weights
        self.conv_v = torch.nn.Conv2d(pool.v_proj.in_features, pool.v_proj.out_features, 1)
        self.conv_l = torch.nn.Conv2d(pool.c_proj.in_features, pool.c_proj.out_features, 1)
        with torch.no_grad():
            self.conv_v.weight.copy_(pool.v_proj.weight[:, :, None, None])
            self.conv_v.bias.copy_(pool.v_proj.bias)
            self.conv_l.weight.copy_(pool.c_proj.weight[:, :, None, None])
            self.conv_l.bias.copy_(pool.c_proj.bias)
        self.visual.attnpool = torch.nn.Identity()
        self.text = model  # the text tower (encode_text); its visual attribute is the trunk above
        self._tokenizer = open_clip.get_tokenizer(OPEN_CLIP_NAME)

    @classmethod
    def create(cls, image_size: int, clip_weights: str | None = None) -> FrozenEncoder:
        return cls(image_size=image_size, clip_weights=clip_weights)

    def _trunk(self, x: torch.Tensor) -> torch.Tensor:
        v = self.visual
        x = v.stem(x.to(v.conv1.weight.dtype))
        return v.layer4(v.layer3(v.layer2(v.layer1(x))))

    def _dense(self, x: torch.Tensor, grounded: bool) -> torch.Tensor:
        feat = self._trunk(x)
        if grounded:
            feat = self.conv_l(self.conv_v(feat))
        return feat

    def _text(self, texts: list[str]) -> torch.Tensor:
        tokens = self._tokenizer(texts).to(self.mean.device)
        return F.normalize(self.text.encode_text(tokens).float(), dim=-1)
