"""SGR (Zhang et al., CoRL 2023): frozen 2D features lifted to the points, PointNeXt-S, fusion, keyframe head.

The semantic branch runs the frozen 2D encoder on every camera image (or reads its cached
dense maps), optionally grounds it in the instruction, reduces it to C1 channels and lifts
it to the points through their source pixels; the geometric branch is PointNeXt-S on the
cropped, FPS-resampled point cloud; the two meet at the 128-channel stage
(:class:`~sgr.nn.fusion.SGRFusion`) and the global vector feeds the shared head of
:class:`~sgr.policies.base.KeyframePolicy`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import torch

from sgr.config import PointPolicyConfig, PolicyInputs
from sgr.data import keys, pointcloud
from sgr.nn.encoders import FrozenEncoder, build_encoder, encoder_class
from sgr.nn.fusion import SGRFusion
from sgr.nn.pointnext import PointFeatures, build_plan
from sgr.nn.semantic import SemanticBranch
from sgr.policies.base import KeyframePolicy, image_observation

#: Colour embedding width the colour-using variants fall back to when ``pointnet.rgb_dim`` is 0.
DEFAULT_RGB_DIM = 64


def with_point_colours(conf: PointPolicyConfig) -> PointPolicyConfig:
    """``conf`` itself when its geometric branch embeds point colours, else a copy with ``rgb_dim = 64``."""
    if conf.pointnet.rgb_dim > 0:
        return conf
    return dataclasses.replace(conf, pointnet=dataclasses.replace(conf.pointnet, rgb_dim=DEFAULT_RGB_DIM))


class SGRPolicy(KeyframePolicy):
    """SGR: frozen 2D encoder -> semantic point features, PointNeXt-S geometry, fusion, keyframe head.

    Batches carry cached frozen features (``B_IMAGE_FEATS`` (B, K, C, h, w), ``B_TEXT_EMB``
    (B, D)); without them the policy runs its frozen encoder on ``B_RGB`` (B, K, H, W, 3)
    (built on first use, see :meth:`attach_encoder`).

    With ``model.language`` the sentence embedding reaches the points (projected and tiled beside
    the proprioception, :class:`~sgr.nn.pointnext.PointFeatures`) and, with the semantic branch, the
    grounding score map too.

    Args:
        conf: the method's settings (its ``pointnet``). inputs: the shared fields.
        semantic: whether the semantic branch is used (False: PointNeXt alone).
        global_head: build the v1 head on the global vector (False: a subclass brings its head).
    """

    def __init__(
        self, conf: PointPolicyConfig, inputs: PolicyInputs, semantic: bool = True, global_head: bool = True
    ) -> None:
        m = inputs
        pn = conf.point_net()
        enc_cls = encoder_class(m.encoder.name)
        point_features = PointFeatures(
            pn.rgb_dim,
            pn.proprio_dim,
            keys.PROPRIO_DIM,
            text_dim=enc_cls.text_dim if m.language else 0,
            lang_dim=pn.lang_dim,
        )
        sem = None
        if semantic:
            sem = SemanticBranch(
                enc_cls.dense_dim(m.language),
                enc_cls.text_dim,
                m.semantic_dim,
                m.language,
                enc_cls.text_projection,
                inputs.augment.feat_drop,
            )
        fusion = SGRFusion(pn, point_features.out_dim, sem, m.semantic_dim)
        super().__init__(conf, inputs, fusion.out_dim if global_head else None)
        self.point_features = point_features
        self.fusion = fusion
        self.uses_semantics = semantic
        self.register_buffer("enc_mean", torch.tensor(enc_cls.MEAN, dtype=torch.float32))
        self.register_buffer("enc_std", torch.tensor(enc_cls.STD, dtype=torch.float32))
        self.register_buffer("enc_image_size", torch.tensor(m.encoder.image_size))
        self.encoder: FrozenEncoder | None = None

    # ------------------------------------------------------------------ frozen encoder
    def attach_encoder(self, encoder: FrozenEncoder | None = None) -> FrozenEncoder:
        """Build (from the config) or adopt the frozen encoder, check it, move it to the policy's device.

        Raises:
            ValueError: the encoder's preprocessing or weights differ from the ones training used.
        """
        m = self.inputs
        enc = (
            encoder
            if encoder is not None
            else build_encoder(m.encoder.name, m.encoder.image_size, m.encoder.clip_weights)
        )
        if enc.name != m.encoder.name or enc.image_size != int(self.enc_image_size):
            raise ValueError(
                f"encoder {enc.name}@{enc.image_size} does not match the policy's "
                f"{m.encoder.name}@{int(self.enc_image_size)}"
            )
        if not (
            torch.allclose(enc.mean.cpu(), self.enc_mean.cpu()) and torch.allclose(enc.std.cpu(), self.enc_std.cpu())
        ):
            raise ValueError(f"encoder {enc.name} preprocessing differs from the checkpoint's")
        if m.encoder_fingerprint and enc.fingerprint() != m.encoder_fingerprint:
            raise ValueError(
                f"encoder {enc.name} weights (fingerprint {enc.fingerprint()}) differ from the ones "
                f"the policy was trained with ({m.encoder_fingerprint})"
            )
        enc.freeze()
        self.encoder = enc.to(self.centre.device)
        return self.encoder

    def _text_embedding(self, batch: Mapping[str, Any]) -> torch.Tensor | None:
        """(B, D) sentence embeddings: cached in the batch, else from the frozen encoder; None without language."""
        if not self.inputs.language:
            return None
        text = batch.get(keys.B_TEXT_EMB)
        if text is None:

            def encode(texts: list[str]) -> torch.Tensor:
                enc = self.encoder if self.encoder is not None else self.attach_encoder()
                with torch.no_grad():
                    return enc.encode_text(texts)

            text = self.sentence_embeddings(batch[keys.B_INSTRUCTION], encode)
        return text.to(self.centre.device, torch.float32)

    def _image_features(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor | None]:
        dev = self.centre.device
        feats = batch.get(keys.B_IMAGE_FEATS)
        if feats is None:
            enc = self.encoder if self.encoder is not None else self.attach_encoder()
            rgb = batch[keys.B_RGB]  # (B, K, H, W, 3) uint8
            b, k = rgb.shape[:2]
            with torch.no_grad():
                d = enc.dense(rgb.reshape(b * k, *rgb.shape[2:]).to(dev), grounded=self.inputs.language)
            feats = d.view(b, k, *d.shape[1:])
        return feats.to(dev, torch.float32), self._text_embedding(batch)

    # ------------------------------------------------------------------ encode
    def network_inputs(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        """What the point network consumes: ``p`` (B, N, 3) normalised, ``f`` (B, C_in, N), ``plan``,
        ``pixels`` (B, N, 3), ``image_feats`` (B, K, C, h, w) or None, ``text`` (B, D) or None, ``image_hw``,
        ``colors`` (B, N, 3) in [-1, 1]."""
        dev = self.centre.device
        text = self._text_embedding(batch)
        p = self.normalize_points(batch[keys.B_POINTS].to(dev, torch.float32))
        colors = batch[keys.B_COLORS].to(dev, torch.float32)
        f = self.point_features(
            colors,
            self.normalize_proprio(batch[keys.B_PROPRIO].to(dev, torch.float32)),
            text,
        )
        plan = {
            k: v.to(dev)
            for k, v in batch.items()
            if isinstance(k, str) and k.startswith((keys.B_FPS_PREFIX, keys.B_NBR_PREFIX, keys.B_ORDER_PREFIX))
        }
        feats, hw = None, (1, 1)
        if self.uses_semantics:
            feats, _ = self._image_features(batch)
            hw = self._image_hw(batch)
        return {
            "p": p,
            "f": f,
            "plan": plan,
            "pixels": batch[keys.B_PIXELS].to(dev),
            "image_feats": feats,
            "text": text,
            "image_hw": hw,
            "colors": colors,
        }

    def encode(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """The SGR vector (B, 512).

        Batch keys: ``points (B, N, 3)`` world, ``colors (B, N, 3)`` in [-1, 1],
        ``pixels (B, N, 3)``, ``proprio (B, 4)``, the plan (``fps_<s>``, ``nbr_<s>``,
        optional ``nbrt_<s>``), and ``image_feats``/``text_emb`` or ``rgb``/``instruction``.
        """
        x = self.network_inputs(batch)
        return self.fusion(x["p"], x["f"], x["plan"], x["pixels"], x["image_feats"], x["text"], x["image_hw"])

    @staticmethod
    def _image_hw(batch: Mapping[str, Any]) -> tuple[int, int]:
        if keys.B_IMAGE_HW in batch:
            h, w = batch[keys.B_IMAGE_HW]
            return int(h), int(w)
        if keys.B_RGB in batch:
            return int(batch[keys.B_RGB].shape[2]), int(batch[keys.B_RGB].shape[3])
        raise KeyError(f"batch needs {keys.B_IMAGE_HW!r} (camera image size) or {keys.B_RGB!r}")

    # ------------------------------------------------------------------ observations
    def prepare_observation(self, obs: Mapping[str, Any]) -> tuple[dict[str, Any], bool]:
        """Raw observation(s) -> (batch, was_batched): back-projection, crop, FPS resampling, plan."""
        views, batched = image_observation(obs, self.inputs.cameras)
        rgb, depth = views[keys.B_RGB], views[keys.DEPTH]  # (B, K, H, W, 3), (B, K, H, W)
        intr, extr = views[keys.INTRINSIC], views[keys.EXTRINSIC]
        proprio, instructions = views[keys.B_PROPRIO], views[keys.B_INSTRUCTION]
        b, _, h, w = depth.shape
        pts, cols, pixs = [], [], []
        for i in range(b):  # the point cache's function, its first draw of sample 0 at seed 0
            xyz, col, pix = pointcloud.observation_points(
                depth[i],
                intr[i],
                extr[i],
                rgb[i],
                self.inputs.bounds,
                self.inputs.num_points,
                candidates_ratio=self.inputs.candidates_ratio,
                num_draws=1,
                seed=pointcloud.resample_seed(0, 0),
            )
            pts.append(xyz[0])
            pixs.append(pix[0])
            cols.append(pointcloud.colors_to_unit(col[0]))
        points = torch.stack(pts)
        batch: dict[str, Any] = {
            keys.B_POINTS: points,
            keys.B_COLORS: torch.stack(cols),
            keys.B_PIXELS: torch.stack(pixs),
            keys.B_PROPRIO: proprio,
            keys.B_RGB: rgb,
            keys.B_INSTRUCTION: instructions,
            keys.B_IMAGE_HW: (h, w),
        }
        batch.update(build_plan(self.normalize_points(points.to(self.centre.device)), self.conf.point_net()))
        return batch, batched


def build(conf: PointPolicyConfig, inputs: PolicyInputs) -> SGRPolicy:
    return SGRPolicy(conf, inputs, semantic=True)
