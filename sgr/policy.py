"""Keyframe policies: the shared action head and losses, and the SGR policy.

A policy exposes ``forward(batch) -> (loss, logs)`` for training and
``predict_action(obs) -> KeyframeAction`` for evaluation. Batches use the
``keys.B_*`` names (see :mod:`sgr.data`); observations use the dataset layout
(``obs/<camera>/rgb`` ... plus ``proprio`` and ``instruction``), batched or not.

Everything a checkpoint needs to act is in the module: the workspace
normalisation, the proprioception statistics and the frozen encoder's
preprocessing are buffers; the frozen encoder itself is rebuilt from the
registry (its weights ship with packages or sit at ``clip_weights``) and checked
against the fingerprint of the weights the training features came from.
"""

from __future__ import annotations

import abc
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from sgr import action as act
from sgr import geometry, keys
from sgr.config import RunConfig
from sgr.encoders import FrozenEncoder, build_encoder, encoder_class
from sgr.fusion import SGRFusion
from sgr.geometric import PointFeatures, build_plan
from sgr.methods import register_method
from sgr.semantic import SemanticBranch

#: Head output layout: translation 3 | rotation 3 x 72 | open 2 | collide 2.
HEAD_DIM = 3 + 3 * keys.ROT_BINS + keys.NUM_OPEN_CLASSES + keys.NUM_COLLISION_CLASSES


def _mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def image_observation(obs: Mapping[str, Any], cameras: Sequence[str]) -> tuple[dict[str, Any], bool]:
    """Raw observation(s) -> (the views as a batch, was_batched).

    Args:
        obs: one observation (``obs/<cam>/rgb (H, W, 3)`` ..., ``proprio (4,)``, ``instruction`` str) or a
            batch of them (leading dim B everywhere, ``instruction`` a list).
        cameras: the K cameras, in the policy's order.
    Returns:
        ``rgb (B, K, H, W, 3)`` uint8, ``depth (B, K, H, W)`` metres, ``intrinsic_cv (B, K, 3, 3)``,
        ``extrinsic_cv (B, K, 3, 4)``, ``proprio (B, 4)`` (float32), ``instruction`` (list of B str) and
        ``image_hw`` (H, W).
    """
    if not cameras:
        raise ValueError("data.cameras is empty: the policy's configuration names no camera")
    batched = np.asarray(obs[keys.obs_key(cameras[0], keys.RGB)]).ndim == 4
    views = keys.stack_cameras(lambda k: obs[k], cameras, axis=1 if batched else 0)

    def tensor(a: Any) -> torch.Tensor:
        t = torch.as_tensor(np.asarray(a))
        return t if batched else t.unsqueeze(0)

    rgb = tensor(views[keys.RGB])
    batch: dict[str, Any] = {
        keys.B_RGB: rgb,
        keys.DEPTH: tensor(views[keys.DEPTH]).float(),
        keys.INTRINSIC: tensor(views[keys.INTRINSIC]).float(),
        keys.EXTRINSIC: tensor(views[keys.EXTRINSIC]).float(),
        keys.B_PROPRIO: tensor(obs[keys.PROPRIO]).float().reshape(-1, keys.PROPRIO_DIM),
        keys.B_IMAGE_HW: (int(rgb.shape[2]), int(rgb.shape[3])),
    }
    instr = obs.get(keys.INSTRUCTION, "")
    batch[keys.B_INSTRUCTION] = list(instr) if batched and not isinstance(instr, str) else [str(instr)] * rgb.shape[0]
    return batch, batched


MIN_VALID_POINTS = 32
"""points with depth inside the workspace box an observation needs before a policy acts on it"""
PROPRIO_MIN_STD = 1e-2
"""proprioception dims with a smaller training std are only centred (see ``set_proprio_stats``)"""


class KeyframePolicy(nn.Module, abc.ABC):
    """Base of every method: normalisation buffers, the action head, the losses and decoding.

    Subclasses implement :meth:`encode` (batch -> (B, feature_dim)) and
    :meth:`prepare_observation` (raw observation -> batch).

    Args:
        cfg: the run configuration (model part used; cameras and point count from data).
        feature_dim: size of the vector :meth:`encode` returns (None: the subclass builds its own head).
    """

    def __init__(self, cfg: RunConfig, feature_dim: int | None) -> None:
        super().__init__()
        self.cfg = cfg
        m = cfg.model
        centre, scale = geometry.bounds_centre_scale(m.bounds)
        self.register_buffer("bounds", torch.tensor(m.bounds, dtype=torch.float32))
        self.register_buffer("centre", centre)
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32))
        self.register_buffer("proprio_mean", torch.zeros(keys.PROPRIO_DIM))
        self.register_buffer("proprio_std", torch.ones(keys.PROPRIO_DIM))
        if feature_dim is not None:  # the global head (SGRv2 brings its own per-point head)
            self.head = _mlp([feature_dim, *m.pointnet.head_mlps, HEAD_DIM])

    # ------------------------------------------------------------------ normalisation
    def set_proprio_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Store proprioception statistics (4,) each.

        A dimension (nearly) constant in the training data (std < ``PROPRIO_MIN_STD``) is
        centred but not scaled: dividing by its tiny std would turn the first unseen value
        at evaluation (a later decision's timestep, a closed gripper) into a 1000-sigma input."""
        std = torch.as_tensor(std, dtype=torch.float32)
        self.proprio_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.proprio_std.copy_(torch.where(std < PROPRIO_MIN_STD, torch.ones_like(std), std))

    def normalize_points(self, p: torch.Tensor) -> torch.Tensor:
        """World (..., 3) -> network frame: (p - centre) / scale (workspace half-extent = 1)."""
        return (p - self.centre) / self.scale

    def normalize_proprio(self, z: torch.Tensor) -> torch.Tensor:
        """(B, 4) -> (B, 4) standardised."""
        return (z - self.proprio_mean) / self.proprio_std

    # ------------------------------------------------------------------ interface
    @abc.abstractmethod
    def encode(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """Batch -> (B, feature_dim) representation."""

    @abc.abstractmethod
    def prepare_observation(self, obs: Mapping[str, Any]) -> tuple[dict[str, Any], bool]:
        """Raw observation(s) -> (a batch :meth:`encode` accepts, whether the input was batched)."""

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Parameters the optimiser updates (frozen encoders excluded)."""
        return [p for p in self.parameters() if p.requires_grad]

    def checkpoint_state(self) -> dict[str, torch.Tensor]:
        """state_dict without frozen-encoder weights (they are rebuilt from the registry)."""
        return {k: v for k, v in self.state_dict().items() if not k.startswith("encoder.")}

    def load_checkpoint_state(self, state: Mapping[str, torch.Tensor]) -> None:
        """Load :meth:`checkpoint_state` output exactly (only frozen-encoder keys may be absent)."""
        missing, unexpected = self.load_state_dict(dict(state), strict=False)
        missing = [k for k in missing if not k.startswith("encoder.")]
        if missing or unexpected:
            raise ValueError(f"checkpoint does not match the policy: missing {missing}, unexpected {unexpected}")

    # ------------------------------------------------------------------ head and loss
    def head_outputs(self, feat: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, D) -> {trans (B, 3) world metres, rot (B, 3, 72), open (B, 2), collide (B, 2)} logits.

        ``trans`` is not clipped to the workspace here (a clip would stop the gradient of
        any output beyond it); :meth:`predict_action` clips the decoded action."""
        out = self.head(feat)
        b = out.shape[0]
        nb = keys.ROT_BINS
        trans = out[:, :3] * self.scale + self.centre
        rot = out[:, 3 : 3 + 3 * nb].reshape(b, 3, nb)
        o = 3 + 3 * nb
        return {"trans": trans, "rot": rot, "open": out[:, o : o + 2], "collide": out[:, o + 2 : o + 4]}

    def translation_loss(
        self, out: Mapping[str, torch.Tensor], pos: torch.Tensor
    ) -> tuple[torch.Tensor, float, dict[str, float]]:
        """The translation term of :meth:`compute_loss`, the one part a method may replace.

        Args:
            out: :meth:`head_outputs`. pos: (B, 3) target positions, world metres.
        Returns:
            (scalar loss, its weight, extra float logs). Here: L1 of ``trans`` (B, 3), weight
            ``model.loss_trans`` (300), no extra logs."""
        return F.l1_loss(out["trans"], pos), self.cfg.model.loss_trans, {}

    def compute_loss(
        self, out: Mapping[str, torch.Tensor], batch: Mapping[str, Any]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The translation term (:meth:`translation_loss`: L1 x300) + CE rotation per axis + CE open +
        CE collide (x1 each)."""
        m = self.cfg.model
        pos = batch[keys.B_ACT_POS].to(out["trans"])
        bins = batch[keys.B_ACT_ROT_BINS].long().to(out["rot"].device)
        opn = batch[keys.B_ACT_OPEN].long().to(out["open"].device)
        col = batch[keys.B_ACT_COLLIDE].long().to(out["collide"].device)
        l_trans, w_trans, trans_logs = self.translation_loss(out, pos)
        l_rot = sum(F.cross_entropy(out["rot"][:, i], bins[:, i]) for i in range(3))
        l_open = F.cross_entropy(out["open"], opn)
        l_col = F.cross_entropy(out["collide"], col)
        loss = w_trans * l_trans + m.loss_rot * l_rot + m.loss_open * l_open + m.loss_collide * l_col
        with torch.no_grad():
            logs = {
                "loss": float(loss.detach()),
                "loss_trans": float(l_trans.detach()),
                "loss_rot": float(l_rot.detach()),
                "loss_open": float(l_open.detach()),
                "loss_collide": float(l_col.detach()),
                "trans_err_m": float((out["trans"] - pos).norm(dim=-1).mean()),
                **trans_logs,
                "rot_acc": float((out["rot"].argmax(-1) == bins).float().mean()),
                "open_acc": float((out["open"].argmax(-1) == opn).float().mean()),
                "collide_acc": float((out["collide"].argmax(-1) == col).float().mean()),
            }
        return loss, logs

    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training step: batch -> (scalar loss, float logs)."""
        return self.compute_loss(self.head_outputs(self.encode(batch)), batch)

    def _check_enough_points(self, obs: Mapping[str, Any]) -> None:
        """:class:`~sgr.observation.ObservationError` unless every sample of a conformed observation
        has ``MIN_VALID_POINTS`` points with depth inside the workspace box: with fewer the action
        is a guess from nothing (all depth missing gave the box's corner)."""
        from sgr.observation import ObservationError

        cams = self.cfg.data.cameras
        depth = torch.as_tensor(np.stack([obs[keys.obs_key(c, keys.DEPTH)] for c in cams], 1))
        intr = torch.as_tensor(np.stack([obs[keys.obs_key(c, keys.INTRINSIC)] for c in cams], 1))
        extr = torch.as_tensor(np.stack([obs[keys.obs_key(c, keys.EXTRINSIC)] for c in cams], 1))
        for i in range(depth.shape[0]):
            pts, _, valid = geometry.multiview_points(depth[i].float(), intr[i].float(), extr[i].float())
            n = int((valid & geometry.crop_mask(pts, self.cfg.model.bounds)).sum())
            if n < MIN_VALID_POINTS:
                where = f"sample {i}: " if depth.shape[0] > 1 else ""
                raise ObservationError(
                    f"{where}{n} points of the cameras {list(cams)} fall inside the workspace box "
                    f"{list(self.cfg.model.bounds)}; at least MIN_VALID_POINTS={MIN_VALID_POINTS} are needed "
                    "(depth in metres, cameras that see the workspace)"
                )

    @torch.no_grad()
    def predict_action(self, obs: Mapping[str, Any], depth_scale: float | None = None) -> act.KeyframeAction:
        """Decoded keyframe action for an observation.

        Args:
            obs: one observation (``obs/<cam>/rgb (H, W, 3)`` uint8, ``obs/<cam>/depth (H, W)``
                metres, ``obs/<cam>/intrinsic_cv (3, 3)``, ``obs/<cam>/extrinsic_cv (3, 4)`` or
                ``(4, 4)`` for every trained camera, ``proprio (4,)``, ``instruction`` str) or a
                batch of them (leading dim B everywhere, ``instruction`` a list): the contract of
                :mod:`sgr.observation`, checked here; any image size is cropped and resized.
            depth_scale: metres per depth unit when depth is not in metres (0.001 for uint16 mm).
        Returns:
            :class:`~sgr.action.KeyframeAction` of numpy arrays: pos (3,), quat (4,) wxyz,
            open (), ignore_collisions () - or with a leading B for a batch.
        Raises:
            sgr.observation.ObservationError (a ValueError): the observation breaks the contract.
        """
        from sgr.observation import conform_observation

        d = self.cfg.data
        obs, batched = conform_observation(
            obs, d.cameras, d.camera_size, language=self.cfg.model.language, depth_scale=depth_scale
        )
        self._check_enough_points(obs)
        was_training = self.training
        self.eval()
        try:
            batch, _ = self.prepare_observation(obs)
            out = self.head_outputs(self.encode(batch))
            trans = torch.maximum(torch.minimum(out["trans"], self.bounds[3:]), self.bounds[:3])
            a = act.decode_logits(trans, out["rot"], out["open"], out["collide"]).numpy()
        finally:
            self.train(was_training)
        return a if batched else a[0]


class SGRPolicy(KeyframePolicy):
    """SGR: frozen 2D encoder -> semantic point features, PointNeXt-S geometry, fusion, keyframe head.

    Batches carry cached frozen features (``B_IMAGE_FEATS`` (B, K, C, h, w), ``B_TEXT_EMB``
    (B, D)); without them the policy runs its frozen encoder on ``B_RGB`` (B, K, H, W, 3)
    (built on first use, see :meth:`attach_encoder`).

    With ``model.language`` the sentence embedding reaches the points (projected and tiled beside
    the proprioception, :class:`~sgr.geometric.PointFeatures`) and, with the semantic branch, the
    grounding score map too.

    Args:
        cfg: the run configuration.
        semantic: whether the semantic branch is used (False: PointNeXt alone).
        global_head: build the v1 head on the global vector (False: a subclass brings its head).
    """

    def __init__(self, cfg: RunConfig, semantic: bool = True, global_head: bool = True) -> None:
        m = cfg.model
        pn = m.point_net()
        enc_cls = encoder_class(m.encoder.name)
        point_features = PointFeatures(
            pn.rgb_dim, pn.proprio_dim, text_dim=enc_cls.text_dim if m.language else 0, lang_dim=pn.lang_dim
        )
        sem = None
        if semantic:
            sem = SemanticBranch(
                enc_cls.dense_dim(m.language),
                enc_cls.text_dim,
                m.semantic_dim,
                m.language,
                enc_cls.text_projection,
            )
        fusion = SGRFusion(pn, point_features.out_dim, sem, m.semantic_dim)
        super().__init__(cfg, fusion.out_dim if global_head else None)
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
        m = self.cfg.model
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
        if not self.cfg.model.language:
            return None
        text = batch.get(keys.B_TEXT_EMB)
        if text is None:
            enc = self.encoder if self.encoder is not None else self.attach_encoder()
            with torch.no_grad():
                text = enc.encode_text(list(batch[keys.B_INSTRUCTION]))
        return text.to(self.centre.device, torch.float32)

    def _image_features(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor | None]:
        dev = self.centre.device
        feats = batch.get(keys.B_IMAGE_FEATS)
        if feats is None:
            enc = self.encoder if self.encoder is not None else self.attach_encoder()
            rgb = batch[keys.B_RGB]  # (B, K, H, W, 3) uint8
            b, k = rgb.shape[:2]
            with torch.no_grad():
                d = enc.dense(rgb.reshape(b * k, *rgb.shape[2:]).to(dev), grounded=self.cfg.model.language)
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
        views, batched = image_observation(obs, self.cfg.data.cameras)
        rgb, depth = views[keys.B_RGB], views[keys.DEPTH]  # (B, K, H, W, 3), (B, K, H, W)
        intr, extr = views[keys.INTRINSIC], views[keys.EXTRINSIC]
        proprio, instructions = views[keys.B_PROPRIO], views[keys.B_INSTRUCTION]
        b, _, h, w = depth.shape
        pts, cols, pixs = [], [], []
        for i in range(b):  # the point cache's function, its first draw of sample 0 at seed 0
            xyz, col, pix = geometry.observation_points(
                depth[i],
                intr[i],
                extr[i],
                rgb[i],
                self.cfg.model.bounds,
                self.cfg.data.num_points,
                candidates_ratio=self.cfg.data.candidates_ratio,
                num_draws=1,
                seed=geometry.resample_seed(0, 0),
            )
            pts.append(xyz[0])
            pixs.append(pix[0])
            cols.append(geometry.colors_to_unit(col[0]))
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
        batch.update(build_plan(self.normalize_points(points.to(self.centre.device)), self.cfg.model.point_net()))
        return batch, batched


@register_method(
    "sgr",
    description="SGR: frozen 2D features lifted to points + PointNeXt-S, fused at the 128-channel stage",
)
def build_sgr(cfg: RunConfig) -> SGRPolicy:
    return SGRPolicy(cfg, semantic=True)
