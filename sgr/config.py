"""Typed, validated configuration of the SGR library.

Every dataclass validates itself in ``__post_init__`` and raises ``ValueError``
quoting the bad value. :class:`RunConfig` is what ``python -m sgr.train``
resolves from a preset plus command-line overrides; it round-trips through
JSON (``RUN/config.json`` and every checkpoint carry it).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

#: Default workspace box (x0, y0, z0, x1, y1, z1), metres, world frame: a 1 m cube over the
#: table in front of a ManiSkill Panda (table top at z = 0, robot base near x = -0.615).
DEFAULT_BOUNDS: tuple[float, ...] = (-0.7, -0.5, -0.02, 0.3, 0.5, 0.98)
PRESETS: tuple[str, ...] = ("smoke", "cpu", "paper")
DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def _positive_int(name: str, value: Any) -> None:
    _check(
        isinstance(value, int) and not isinstance(value, bool) and value > 0,
        f"{name} must be a positive integer, got {value!r}",
    )


def _prob(name: str, value: Any) -> None:
    _check(
        isinstance(value, (int, float)) and 0.0 <= float(value) <= 1.0,
        f"{name} must be a probability in [0, 1], got {value!r}",
    )


@dataclass
class EncoderConfig:
    """The frozen 2D encoder of the semantic branch."""

    name: str = "effnet-lite0"
    """Registry name: ``clip-rn50``, ``effnet-lite0`` or ``random`` (see :mod:`sgr.encoders`)."""
    image_size: int = 256
    """Side of the square image the encoder sees (camera images are bilinearly resized, 128 -> 256)."""
    clip_weights: str | None = None
    """Local CLIP RN50 checkpoint (open_clip state dict or OpenAI ``RN50.pt``); None = ``pretrained="openai"``."""

    def __post_init__(self) -> None:
        from sgr.encoders import encoder_names  # local import: the registry imports this module

        _check(self.name in encoder_names(), f"unknown encoder {self.name!r}; choose from {encoder_names()}")
        _positive_int("encoder.image_size", self.image_size)
        _check(
            self.clip_weights is None or isinstance(self.clip_weights, str),
            f"encoder.clip_weights must be a path or None, got {self.clip_weights!r}",
        )


@dataclass
class PointNetConfig:
    """PointNeXt-S geometric branch (the official SGR configuration by default)."""

    width: int = 32
    """Channels of the stem; doubled by every stride-2 stage."""
    strides: tuple[int, ...] = (1, 2, 2, 2, 2, 1)
    """Per-stage downsampling; the first 1 is the stem, a trailing 1 the global (all-point) stage."""
    blocks: tuple[int, ...] = (1, 1, 1, 1, 1, 1)
    """Blocks per stage: the set abstraction, then ``blocks - 1`` InvResMLP blocks (PointNeXt-S: all 1;
    PointNeXt-XL, SGRv2's paper size: 1, 4, 7, 4, 4). The stem (stage 0) has one."""
    radius: float = 0.15
    """Ball-query radius of the first stride-2 stage, in normalised coordinates (workspace half-extent = 1)."""
    radius_scaling: float = 1.5
    """Radius factor per stride-2 stage."""
    nsample: int = 32
    """Neighbours per ball query."""
    sa_layers: int = 2
    """Shared-MLP layers per set abstraction."""
    sa_use_res: bool = True
    """Residual (skip-conv) connection in the stride-2 set abstractions."""
    proprio_dim: int = 32
    """Proprioception is embedded by a linear layer to this many channels and tiled over the points."""
    rgb_dim: int = 0
    """Point colours are embedded by a linear layer 3 -> this (0 = no colour in the geometric branch: the
    paper's SGR; ``sgr-rgb-points`` and ``pointnext-lfs`` use 64)."""
    lang_dim: int = 32
    """With ``model.language`` the sentence embedding is embedded by a linear layer to this many channels
    and tiled over the points, beside the proprioception (language at the points)."""
    fuse_stage: int = 2
    """Semantic features are concatenated after this stage (stage 2 = the 128-channel stage)."""
    head_mlps: tuple[int, ...] = (512, 256)
    """Hidden sizes of the action head."""

    def __post_init__(self) -> None:
        self.strides = tuple(int(s) for s in self.strides)
        self.blocks = tuple(int(b) for b in self.blocks)
        self.head_mlps = tuple(int(h) for h in self.head_mlps)
        _positive_int("pointnet.width", self.width)
        _check(
            len(self.strides) >= 2 and self.strides[0] == 1,
            f"pointnet.strides must start with the stem's 1, got {self.strides!r}",
        )
        _check(
            all(s in (1, 2, 4) for s in self.strides),
            f"pointnet.strides must be 1, 2 or 4, got {self.strides!r}",
        )
        _check(
            all(s > 1 for s in self.strides[1:-1]),
            f"pointnet.strides: only the first and last stage may have stride 1, got {self.strides!r}",
        )
        _check(
            len(self.blocks) == len(self.strides) and all(b >= 1 for b in self.blocks) and self.blocks[0] == 1,
            f"pointnet.blocks must be one count >= 1 per stage, 1 for the stem, got {self.blocks!r}",
        )
        _check(
            self.strides[-1] != 1 or self.blocks[-1] == 1,
            f"pointnet.blocks: the global (stride 1) stage takes no InvResMLP blocks, got {self.blocks!r}",
        )
        _check(self.radius > 0, f"pointnet.radius must be > 0, got {self.radius!r}")
        _check(self.radius_scaling > 0, f"pointnet.radius_scaling must be > 0, got {self.radius_scaling!r}")
        _positive_int("pointnet.nsample", self.nsample)
        _positive_int("pointnet.sa_layers", self.sa_layers)
        _positive_int("pointnet.proprio_dim", self.proprio_dim)
        _positive_int("pointnet.lang_dim", self.lang_dim)
        _check(
            isinstance(self.rgb_dim, int) and self.rgb_dim >= 0,
            f"pointnet.rgb_dim must be >= 0, got {self.rgb_dim!r}",
        )
        _check(
            1 <= self.fuse_stage < len(self.strides) - (self.strides[-1] == 1),
            f"pointnet.fuse_stage must name a downsampling stage, got {self.fuse_stage!r}",
        )
        _check(
            len(self.head_mlps) > 0 and all(h > 0 for h in self.head_mlps),
            f"pointnet.head_mlps must be positive sizes, got {self.head_mlps!r}",
        )

    # derived --------------------------------------------------------------------------
    def channels(self) -> list[int]:
        """Output channels of every stage: [32, 64, 128, 256, 512, 512] for PointNeXt-S."""
        out, w = [], self.width
        for s in self.strides:
            if s != 1:
                w *= 2
            out.append(w)
        return out

    def radii(self) -> list[float]:
        """Ball-query radius of every stage (openpoints ``_to_full_list`` with one block per stage)."""
        out, r = [], self.radius
        for s in self.strides:
            out.append(r)
            if s != 1:
                r *= self.radius_scaling
        return out

    def down_stages(self) -> list[int]:
        """Indices of the stages that subsample (FPS + ball query)."""
        return [i for i, s in enumerate(self.strides) if i > 0 and s != 1]

    def stage_sizes(self, num_points: int) -> list[int]:
        """Points after every stage for ``num_points`` inputs (the global stage keeps its input count)."""
        out, n = [], num_points
        for s in self.strides:
            n = n // s if s != 1 else n
            out.append(n)
        return out


def _sgrv2_pointnet() -> PointNetConfig:
    return PointNetConfig(strides=(1, 2, 2, 2, 2), blocks=(1, 1, 1, 1, 1), rgb_dim=64)


@dataclass
class LocalityConfig:
    """SGRv2 (``--method sgrv2``): an encoder-decoder point network and the locality head.

    Every point predicts an offset from its own position, rotation / gripper / collision
    distributions and two attention logits; the action is their softmax-weighted pooling.
    Training adds dense supervision: per-point losses weighted by ``softmax(-d / T)``, d the
    point's distance to the target position (SGRv2, Zhang et al. 2024)."""

    pointnet: PointNetConfig = field(default_factory=_sgrv2_pointnet)
    """Encoder sizes (no global stage: the decoder brings every stage back to the points)."""
    head_dim: int = 128
    """Hidden width of the per-point head (official pointnext-xl_seg: 256)."""
    temperature_trans: float = 0.1
    """T (metres) of the per-point translation loss weights."""
    temperature_rot: float = 0.3
    """T (metres) of the per-point rotation / gripper / collision loss weights."""
    dense_loss: float = 1.0
    """Weight of the per-point (dense) losses relative to the pooled ones (0 = no dense supervision)."""
    grounding: bool = False
    """With language: a sentence-queried attention over the points pools the feature and the position
    of what the instruction names, and every point's offset sees them (relative to itself)
    (``sgr.train --grounding``). ``sgr.train``'s default ``auto`` turns it on for relational
    instructions (the task's ``RELATIONAL``, in ``meta.json``) whose object's position the dataset
    records (``grounding/pos``)."""
    grounding_loss: float = 1.0
    """Weight of the grounding attention's cross-entropy against ``softmax(-d / temperature_ground)``,
    d the point's distance to the instructed object (datasets that record ``grounding/pos``)."""
    temperature_ground: float = 0.02
    """T (metres) of the grounding attention's target distribution."""
    vote_radius: float = 0.06
    """Inference only: the translation is the weighted mean of the point votes (``p_i + o_i``) within
    this distance (metres) of the heaviest mode of the votes (the vote with the most weight within
    it), not of all of them; where the weights split between two objects the mean lands between
    them. 0 pools every vote (the official code). Training's pooled loss always uses every vote.
    A configuration written before this field reads as 0, the pooling its checkpoints were
    evaluated with."""

    def __post_init__(self) -> None:
        if isinstance(self.pointnet, dict):
            self.pointnet = PointNetConfig(**self.pointnet)
        _check(
            self.pointnet.strides[-1] != 1,
            f"sgrv2.pointnet.strides must not end in a global stage (1), got {self.pointnet.strides!r}",
        )
        _positive_int("sgrv2.head_dim", self.head_dim)
        for name in ("temperature_trans", "temperature_rot", "temperature_ground"):
            v = getattr(self, name)
            _check(isinstance(v, (int, float)) and v > 0, f"sgrv2.{name} must be > 0, got {v!r}")
        for name in ("dense_loss", "grounding_loss", "vote_radius"):
            v = getattr(self, name)
            _check(isinstance(v, (int, float)) and v >= 0, f"sgrv2.{name} must be >= 0, got {v!r}")
        _check(isinstance(self.grounding, bool), f"sgrv2.grounding must be true or false, got {self.grounding!r}")


#: SGRv2 sizes of the presets: CPU-sized PointNeXt-S encoder-decoder (smoke, cpu) and the official
#: ``pointnext-xl_seg`` configuration (paper: blocks 1 4 7 4 4, strides 1 4 4 4 4, width 64, head 256).
SGRV2_PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {"head_dim": 32},
    "cpu": {},
    "paper": {
        "pointnet": {
            "width": 64,
            "strides": (1, 4, 4, 4, 4),
            "blocks": (1, 4, 7, 4, 4),
            "rgb_dim": 64,
            "radius": 0.1,
            "radius_scaling": 2.0,
            "sa_layers": 1,
            "sa_use_res": False,
        },
        "head_dim": 256,
    },
}


def sgrv2_preset(name: str) -> LocalityConfig:
    """The SGRv2 sizes of a preset (see :data:`SGRV2_PRESETS`)."""
    d = dict(SGRV2_PRESETS[name])
    pn = dataclasses.asdict(_sgrv2_pointnet())
    pn.update(d.pop("pointnet", {}))
    return LocalityConfig(pointnet=PointNetConfig(**pn), **d)


@dataclass
class PerActConfig:
    """The PerAct-style voxel baseline (``--method peract``, :mod:`sgr.baselines.peract`)."""

    voxel_size: int = 100
    """V: voxels per side of the workspace grid (PerAct: 100)."""
    patch_size: int = 5
    """Side of the 3D-conv patches (PerAct: 5, so 20^3 tokens); must divide ``voxel_size``."""
    voxel_dim: int = 64
    """Channels of the voxel preprocessing and patch embeddings (PerAct: 64)."""
    num_latents: int = 2048
    """Perceiver latents (PerAct: 2048)."""
    latent_dim: int = 512
    """Channels of the latents (PerAct: 512)."""
    depth: int = 6
    """Latent self-attention layers (PerAct: 6)."""
    heads: int = 8
    """Heads of the latent self-attention (cross-attention uses one, as PerAct)."""
    lang_tokens: int = 8
    """Language tokens made from the frozen sentence embedding (with ``model.language``)."""
    loss_trans_ce: float = 1.0
    """Weight of the translation Q-map cross-entropy (PerAct: 1)."""

    def __post_init__(self) -> None:
        for name in (
            "voxel_size",
            "patch_size",
            "voxel_dim",
            "num_latents",
            "latent_dim",
            "depth",
            "heads",
            "lang_tokens",
        ):
            _positive_int(f"peract.{name}", getattr(self, name))
        _check(
            self.voxel_size % self.patch_size == 0,
            f"peract.patch_size={self.patch_size!r} must divide peract.voxel_size={self.voxel_size!r}",
        )
        _check(
            self.latent_dim % self.heads == 0,
            f"peract.heads={self.heads!r} must divide peract.latent_dim={self.latent_dim!r}",
        )
        _check(
            isinstance(self.loss_trans_ce, (int, float)) and self.loss_trans_ce >= 0,
            f"peract.loss_trans_ce must be >= 0, got {self.loss_trans_ce!r}",
        )


#: PerAct sizes of the presets: a grid a CPU step can take (smoke, cpu) and PerAct's own (paper).
PERACT_PRESETS: dict[str, dict[str, int]] = {
    "smoke": {
        "voxel_size": 16,
        "patch_size": 4,
        "voxel_dim": 16,
        "num_latents": 32,
        "latent_dim": 64,
        "depth": 2,
        "heads": 4,
    },
    "cpu": {
        "voxel_size": 40,
        "patch_size": 5,
        "voxel_dim": 32,
        "num_latents": 256,
        "latent_dim": 256,
        "depth": 4,
        "heads": 8,
    },
    "paper": {},
}


@dataclass
class ModelConfig:
    """The policy: method, encoder, branches, head and loss."""

    method: str = "sgr"
    """Method registry name (:mod:`sgr.methods`; checked when the policy is built, so that a
    configuration validates without importing every model)."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    pointnet: PointNetConfig = field(default_factory=PointNetConfig)
    peract: PerActConfig = field(default_factory=PerActConfig)
    sgrv2: LocalityConfig = field(default_factory=LocalityConfig)
    pretrained_weights: str | None = None
    """Local checkpoint of a method's pretrained backbone (``r3m``: R3M's ``model.pt``; ``pointnext-ulip``)."""
    semantic_dim: int = 128
    """C1: channels of the point-wise semantic features (the 1x1 conv after the encoder)."""
    language: bool = False
    """Ground the image features in the instruction (score map) - multi-task and generalization runs."""
    bounds: tuple[float, ...] = DEFAULT_BOUNDS
    """Workspace box (x0, y0, z0, x1, y1, z1), metres."""
    loss_trans: float = 300.0
    loss_rot: float = 1.0
    loss_open: float = 1.0
    loss_collide: float = 1.0
    encoder_fingerprint: str = ""
    """Checksum of the frozen encoder weights the features were computed with (filled by the trainer)."""

    def __post_init__(self) -> None:
        if isinstance(self.encoder, dict):
            self.encoder = EncoderConfig(**self.encoder)
        if isinstance(self.pointnet, dict):
            self.pointnet = PointNetConfig(**self.pointnet)
        if isinstance(self.peract, dict):
            self.peract = PerActConfig(**self.peract)
        if isinstance(self.sgrv2, dict):
            self.sgrv2 = LocalityConfig(**self.sgrv2)
        _check(
            self.pretrained_weights is None or isinstance(self.pretrained_weights, str),
            f"model.pretrained_weights must be a path or None, got {self.pretrained_weights!r}",
        )
        _check(
            isinstance(self.method, str) and self.method != "",
            f"model.method must be a method name, got {self.method!r}",
        )
        _positive_int("model.semantic_dim", self.semantic_dim)
        self.bounds = tuple(float(b) for b in self.bounds)
        _check(
            len(self.bounds) == 6
            and all(math.isfinite(b) for b in self.bounds)
            and all(self.bounds[i] < self.bounds[i + 3] for i in range(3)),
            f"model.bounds must be (x0, y0, z0, x1, y1, z1) with x0 < x1 etc., got {self.bounds!r}",
        )
        for name in ("loss_trans", "loss_rot", "loss_open", "loss_collide"):
            v = getattr(self, name)
            _check(isinstance(v, (int, float)) and v >= 0, f"model.{name} must be >= 0, got {v!r}")

    def point_net(self) -> PointNetConfig:
        """The point network configuration the method uses (sampling plans and caches follow it)."""
        return self.sgrv2.pointnet if self.method == "sgrv2" else self.pointnet


@dataclass
class DataConfig:
    """Datasets, point sampling and the caches beside them."""

    datasets: tuple[str, ...] = ()
    """Dataset directories (each with samples.h5 and meta.json); several = multi-task, task-balanced."""
    cameras: tuple[str, ...] = ()
    """Camera names, in the order the policy stacks them; () = every camera the datasets record, in
    their order (``sgr.train`` resolves it from the datasets' ``cameras`` attribute)."""
    num_points: int = 4096
    """N, points per sample after the crop and FPS resampling."""
    candidates_ratio: float = 1200 / 1024
    """FPS keeps ceil(N * ratio) candidates; each resampling draws N of them (official SGR)."""
    resamples: int = 4
    """R: precomputed resamplings per sample (the FPS-resampling augmentation picks one per step)."""
    num_workers: int = 0
    """DataLoader worker processes."""
    seed: int = 0
    """Seed of the cached resamplings."""
    camera_size: tuple[int, int] | None = None
    """(H, W) of the training images, set by the trainer from the datasets; ``predict_action``
    crops and resizes other sizes to it (None: not recorded, images are used as they come)."""

    def __post_init__(self) -> None:
        self.datasets = tuple(str(d) for d in self.datasets)
        self.cameras = tuple(self.cameras)
        if self.camera_size is not None:
            _check(
                len(self.camera_size) == 2 and all(isinstance(v, int) and v > 0 for v in self.camera_size),
                f"data.camera_size must be (H, W) positive ints, got {self.camera_size!r}",
            )
            self.camera_size = (int(self.camera_size[0]), int(self.camera_size[1]))
        _check(
            all(isinstance(c, str) and c for c in self.cameras) and len(set(self.cameras)) == len(self.cameras),
            f"data.cameras must be distinct names, got {self.cameras!r}",
        )
        _positive_int("data.num_points", self.num_points)
        _check(self.num_points >= 16, f"data.num_points must be >= 16, got {self.num_points!r}")
        _check(
            isinstance(self.candidates_ratio, (int, float)) and self.candidates_ratio >= 1,
            f"data.candidates_ratio must be >= 1, got {self.candidates_ratio!r}",
        )
        _positive_int("data.resamples", self.resamples)
        _check(
            isinstance(self.num_workers, int) and self.num_workers >= 0,
            f"data.num_workers must be >= 0, got {self.num_workers!r}",
        )


@dataclass
class AugmentConfig:
    """Training augmentation (official SGR values)."""

    se3: bool = True
    """Perturb points and action together by a random translation and yaw."""
    translation: float = 0.125
    """Uniform translation range per axis, +- metres."""
    yaw_deg: float = 45.0
    """Uniform yaw range about the keyframe position, +- degrees (0 = off; the trainer turns it off for
    generalization datasets, whose keyframes point down with a fixed yaw that a rotated scene hides)."""
    yaw_step_deg: float = 5.0
    """Yaws are multiples of this (official SGR: 5 degrees, the rotation bins); 0 = continuous."""
    color_drop: float = 0.2
    """Probability that a sample's colours are all replaced by zeros (0.2 single, 0.4 multi, 0 generalization)."""
    resample: bool = True
    """Pick one of the R cached FPS resamplings at random (else always the first)."""

    def __post_init__(self) -> None:
        _check(self.translation >= 0, f"augment.translation must be >= 0, got {self.translation!r}")
        _check(0 <= self.yaw_deg <= 180, f"augment.yaw_deg must be in [0, 180], got {self.yaw_deg!r}")
        _check(
            0 <= self.yaw_step_deg <= 180,
            f"augment.yaw_step_deg must be in [0, 180], got {self.yaw_step_deg!r}",
        )
        _prob("augment.color_drop", self.color_drop)


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping."""

    preset: str = "cpu"
    iters: int = 2000
    batch_size: int = 8
    lr: float = 3e-4
    """3e-4 single-task, 1e-3 multi-task and for the short cpu preset (resolved by the trainer unless given)."""
    weight_decay: float = 1e-6
    warmup: int = 200
    """Linear warm-up steps before the cosine decay."""
    save_every: int = 500
    log_every: int = 10
    seed: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        _check(self.preset in PRESETS, f"unknown preset {self.preset!r}; choose from {PRESETS}")
        _positive_int("train.iters", self.iters)
        _positive_int("train.batch_size", self.batch_size)
        _check(
            isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0,
            f"train.lr must be a finite number > 0, got {self.lr!r}",
        )
        _check(
            math.isfinite(self.weight_decay) and self.weight_decay >= 0,
            f"train.weight_decay must be a finite number >= 0, got {self.weight_decay!r}",
        )
        _check(
            isinstance(self.warmup, int) and self.warmup >= 0,
            f"train.warmup must be >= 0, got {self.warmup!r}",
        )
        _check(
            self.warmup < self.iters,
            f"train.warmup ({self.warmup}) must be below train.iters ({self.iters}): "
            "the learning rate would never leave its warm-up",
        )
        _positive_int("train.save_every", self.save_every)
        _positive_int("train.log_every", self.log_every)
        _check(isinstance(self.seed, int), f"train.seed must be an integer, got {self.seed!r}")
        _check(
            self.device in DEVICES or self.device.startswith("cuda:"),
            f"train.device must be one of {DEVICES} or cuda:N, got {self.device!r}",
        )


SCHEMA_VERSION = 2
"""The version of :class:`RunConfig`'s stored form. 1: stored without a version, before
``model.sgrv2.vote_radius`` (those runs pooled every vote); 2: the version recorded. A change
that reads old run files differently adds a version and a step to :func:`migrate`."""


def migrate(stored: dict[str, Any]) -> dict[str, Any]:
    """A configuration stored by any version of this project (a checkpoint's, ``RUN/config.json``)
    in today's terms: the one place where old run files are read as they were meant."""
    d = copy.deepcopy(dict(stored))
    version = d.pop("schema_version", 1)
    if not isinstance(version, int) or version > SCHEMA_VERSION:
        raise ValueError(
            f"configuration schema_version {version!r} is newer than this code's ({SCHEMA_VERSION}); update the project"
        )
    if version < 2:  # before vote_radius: the action was the mean of every vote
        sgrv2 = (d.get("model") or {}).get("sgrv2")
        if isinstance(sgrv2, dict):
            sgrv2.setdefault("vote_radius", 0.0)
    d["schema_version"] = SCHEMA_VERSION
    return d


@dataclass
class RunConfig:
    """Everything one training run needs; saved as ``RUN/config.json`` and in every checkpoint.
    Build one from a plain dict with :meth:`from_dict` (missing fields take today's defaults) and
    read a stored one with :meth:`from_stored` (through :func:`migrate`)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        _check(
            self.schema_version == SCHEMA_VERSION,
            f"schema_version={self.schema_version!r}: a stored configuration reads through "
            f"RunConfig.from_stored (this code writes {SCHEMA_VERSION})",
        )
        if isinstance(self.model, dict):
            self.model = ModelConfig(**self.model)
        if isinstance(self.data, dict):
            self.data = DataConfig(**self.data)
        if isinstance(self.augment, dict):
            self.augment = AugmentConfig(**self.augment)
        if isinstance(self.train, dict):
            self.train = TrainConfig(**self.train)
        pn = self.model.point_net()
        stages = pn.stage_sizes(self.data.num_points)
        _check(
            min(stages) >= 1,
            f"data.num_points={self.data.num_points!r} is too small for strides {pn.strides!r}",
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        return cls(**{k: v for k, v in d.items()})

    @classmethod
    def from_json(cls, text: str) -> RunConfig:
        return cls.from_dict(json.loads(text))

    @classmethod
    def from_stored(cls, d: dict[str, Any]) -> RunConfig:
        """A configuration a run stored, of any schema version (:func:`migrate`)."""
        return cls.from_dict(migrate(d))


def preset(name: str) -> RunConfig:
    """The base configuration of a preset.

    * ``smoke``: seconds on a laptop CPU - 256 points, batch 2, 20 steps, tiny caches.
    * ``cpu``: the CPU-sized run - 1024 points, batch 8, 2000 steps.
    * ``paper``: the paper's single-task sizes - 4096 points, batch 32, 40 000 steps
      (GPU; several datasets switch lr to 1e-3 and colour drop to 0.4 in the trainer).

    The ``peract`` grid follows the preset: 16^3 (smoke), 40^3 (cpu), PerAct's 100^3 (paper).
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {PRESETS}")
    model = ModelConfig(peract=PerActConfig(**PERACT_PRESETS[name]), sgrv2=sgrv2_preset(name))
    if name == "smoke":
        return RunConfig(
            model=model,
            data=DataConfig(num_points=256, resamples=2),
            train=TrainConfig(preset="smoke", iters=20, batch_size=2, save_every=10, log_every=1, warmup=5),
        )
    if name == "cpu":
        return RunConfig(
            model=model,
            data=DataConfig(num_points=1024, resamples=4),
            train=TrainConfig(preset="cpu", iters=2000, batch_size=8, save_every=500, log_every=10),
        )
    return RunConfig(
        model=model,
        data=DataConfig(num_points=4096, resamples=4, num_workers=4),
        train=TrainConfig(preset="paper", iters=40000, batch_size=32, save_every=2000, log_every=50),
    )


def replace(cfg: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that re-runs validation."""
    return dataclasses.replace(cfg, **changes)
