"""The base of every policy: normalisation, the shared keyframe head, the losses and decoding.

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

from sgr.config import PolicyConfig, PolicyInputs, RunConfig
from sgr.data import action as act
from sgr.data import keys, pointcloud
from sgr.nn.precision import autocast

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


def _float32(x: Any) -> Any:
    """Floating tensors of ``x`` (a tensor, or a dict / tuple / list of them) as float32."""
    if isinstance(x, torch.Tensor):
        return x.float() if x.is_floating_point() else x
    if isinstance(x, Mapping):
        return {k: _float32(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return type(x)(_float32(v) for v in x)
    return x


MIN_VALID_POINTS = 32
"""points with depth inside the workspace box an observation needs before a policy acts on it"""
PROPRIO_MIN_STD = 1e-2
"""proprioception dims with a smaller training std are only centred (see ``set_proprio_stats``)"""


class KeyframePolicy(nn.Module, abc.ABC):
    """Base of every method: normalisation buffers, the action head, the losses and decoding.

    Subclasses implement :meth:`encode` (batch -> (B, feature_dim)) and
    :meth:`prepare_observation` (raw observation -> batch).

    Args:
        conf: the method's own settings (``model.policy``, its folder's configuration class).
        inputs: the shared fields it is built from (cameras, points, workspace, encoder, losses).
        feature_dim: size of the vector :meth:`encode` returns (None: the subclass builds its own head).

    Attributes:
        conf, inputs: as given. cfg: the run configuration it was built from, set by
            :func:`sgr.policies.build_policy` (what a checkpoint stores; the model never reads it).
    """

    cfg: RunConfig | None = None

    def __init__(self, conf: PolicyConfig, inputs: PolicyInputs, feature_dim: int | None) -> None:
        super().__init__()
        self.conf, self.inputs = conf, inputs
        centre, scale = pointcloud.bounds_centre_scale(inputs.bounds)
        self.register_buffer("bounds", torch.tensor(inputs.bounds, dtype=torch.float32))
        self.register_buffer("centre", centre)
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32))
        self.register_buffer("proprio_mean", torch.zeros(keys.PROPRIO_DIM))
        self.register_buffer("proprio_std", torch.ones(keys.PROPRIO_DIM))
        if feature_dim is not None:  # the global head (SGRv2 brings its own per-point head)
            self.head = _mlp([feature_dim, *conf.head_sizes(), HEAD_DIM])
        self.precision = inputs.precision
        """the autocast :meth:`encode_amp` runs the encoder under (``fp32``: none); not saved with the
        weights, so one checkpoint acts in any precision (:func:`sgr.checkpoint.load_policy`)"""
        self.sentences: dict[str, torch.Tensor] = {}
        """instruction -> its ``(D,)`` frozen sentence embedding as training read it (the feature
        caches'): a checkpoint's ``"sentences"`` entry, so that acting on an instruction the policy
        trained on needs no text encoder (loading one costs seconds a process; its embedding of one
        sentence alone differs from the cache's batch of them in the last float bits)"""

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

    def encode_amp(self, batch: Mapping[str, Any]) -> Any:
        """:meth:`encode` under the autocast of :attr:`precision`, its tensors given back in float32:
        the networks' products run in the reduced type, the pooling, decoding and losses after
        them in float32 (:mod:`sgr.nn.precision`)."""
        if self.precision == "fp32":
            return self.encode(batch)
        with autocast(self.centre.device.type, self.precision):
            enc = self.encode(batch)
        return _float32(enc)

    def trainable_parameters(self) -> list[nn.Parameter]:
        """Parameters the optimiser updates (frozen encoders excluded)."""
        return [p for p in self.parameters() if p.requires_grad]

    def remember_sentences(self, sentences: Mapping[str, Any]) -> None:
        """Keep these instructions' embeddings (str -> ``(D,)``) for :meth:`sentence_embeddings`."""
        self.sentences.update(
            {str(t): torch.as_tensor(np.asarray(v), dtype=torch.float32) for t, v in sentences.items()}
        )

    def sentence_state(self) -> dict[str, Any] | None:
        """The checkpoint's ``"sentences"`` entry: ``{"texts": [str] * T, "embeddings": (T, D)}`` (None if none)."""
        if not self.sentences:
            return None
        texts = sorted(self.sentences)
        return {"texts": texts, "embeddings": torch.stack([self.sentences[t] for t in texts])}

    def load_sentence_state(self, state: Mapping[str, Any] | None) -> None:
        """Read :meth:`sentence_state` output (None: an older checkpoint, which stored none)."""
        if state:
            self.remember_sentences(dict(zip(state["texts"], state["embeddings"])))

    def sentence_embeddings(self, texts: Sequence[str], encode: Any) -> torch.Tensor:
        """(B, D) float32 embeddings of B instructions: the remembered ones where every instruction
        is remembered, else ``encode(list of B str)`` (the frozen text encoder)."""
        known = self.sentences
        if known and all(t in known for t in texts):
            return torch.stack([known[t] for t in texts])
        return encode(list(texts))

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
        return F.l1_loss(out["trans"], pos), self.inputs.loss_trans, {}

    def compute_loss(
        self, out: Mapping[str, torch.Tensor], batch: Mapping[str, Any]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The translation term (:meth:`translation_loss`: L1 x300) + CE rotation per axis + CE open +
        CE collide (x1 each)."""
        m = self.inputs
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
        return self.compute_loss(self.head_outputs(self.encode_amp(batch)), batch)

    def _check_enough_points(self, obs: Mapping[str, Any]) -> None:
        """:class:`~sgr.data.observation.ObservationError` unless every sample of a conformed observation
        has ``MIN_VALID_POINTS`` points with depth inside the workspace box: with fewer the action
        is a guess from nothing (all depth missing gave the box's corner)."""
        from sgr.data.observation import ObservationError

        cams = self.inputs.cameras
        depth = torch.as_tensor(np.stack([obs[keys.obs_key(c, keys.DEPTH)] for c in cams], 1))
        intr = torch.as_tensor(np.stack([obs[keys.obs_key(c, keys.INTRINSIC)] for c in cams], 1))
        extr = torch.as_tensor(np.stack([obs[keys.obs_key(c, keys.EXTRINSIC)] for c in cams], 1))
        for i in range(depth.shape[0]):
            pts, _, valid = pointcloud.multiview_points(depth[i].float(), intr[i].float(), extr[i].float())
            n = int((valid & pointcloud.crop_mask(pts, self.inputs.bounds)).sum())
            if n < MIN_VALID_POINTS:
                where = f"sample {i}: " if depth.shape[0] > 1 else ""
                raise ObservationError(
                    f"{where}{n} points of the cameras {list(cams)} fall inside the workspace box "
                    f"{list(self.inputs.bounds)}; at least MIN_VALID_POINTS={MIN_VALID_POINTS} are needed "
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
                :mod:`sgr.data.observation`, checked here; any image size is cropped and resized.
            depth_scale: metres per depth unit when depth is not in metres (0.001 for uint16 mm).
        Returns:
            :class:`~sgr.data.action.KeyframeAction` of numpy arrays: pos (3,), quat (4,) wxyz,
            open (), ignore_collisions () - or with a leading B for a batch.
        Raises:
            sgr.data.observation.ObservationError (a ValueError): the observation breaks the contract.
        """
        from sgr.data.observation import conform_observation

        i = self.inputs
        obs, batched = conform_observation(obs, i.cameras, i.camera_size, language=i.language, depth_scale=depth_scale)
        self._check_enough_points(obs)
        was_training = self.training
        self.eval()
        try:
            batch, _ = self.prepare_observation(obs)
            out = self.head_outputs(self.encode_amp(batch))
            trans = torch.maximum(torch.minimum(out["trans"], self.bounds[3:]), self.bounds[:3])
            a = act.decode_logits(trans, out["rot"], out["open"], out["collide"]).numpy()
        finally:
            self.train(was_training)
        return a if batched else a[0]
