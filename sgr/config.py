"""Typed, validated configuration of a training run: model, data, augmentation, training.

Every dataclass validates itself in ``__post_init__`` and raises ``ValueError``
quoting the bad value. :class:`RunConfig` is what ``python -m sgr.train``
resolves from a preset plus command-line overrides; it round-trips through
JSON (``RUN/config.json`` and every checkpoint carry it).

A method's own settings are one entry, ``model.policy``, of the class its folder declares
(``sgr/policies/<name>/configuration_<name>.py``, named by its ``METHOD.config``; LeRobot's
``configuration_<name>.py``): the entry's type is chosen by ``model.method``. A method with no
settings of its own takes :class:`PointPolicyConfig` (the shared point network, in
:mod:`sgr.nn.config`). The classes are looked up in a registry that the method registry
(:mod:`sgr.policies`) fills when it discovers the folders (:mod:`sgr.utils.providers`): this module
imports no policy.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from sgr.nn.config import PointNetConfig
from sgr.nn.precision import PRECISIONS
from sgr.utils import providers
from sgr.utils.checks import check, positive_int, probability

#: Default workspace box (x0, y0, z0, x1, y1, z1), metres, world frame: a 1 m cube over the
#: table in front of a ManiSkill Panda (table top at z = 0, robot base near x = -0.615).
DEFAULT_BOUNDS: tuple[float, ...] = (-0.7, -0.5, -0.02, 0.3, 0.5, 0.98)
PRESETS: tuple[str, ...] = ("smoke", "cpu", "paper")
DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")


@dataclass
class EncoderConfig:
    """The frozen 2D encoder of the semantic branch."""

    name: str = "effnet-lite0"
    """Registry name: ``clip-rn50``, ``effnet-lite0`` or ``random`` (see :mod:`sgr.nn.encoders`)."""
    image_size: int = 256
    """Side of the square image the encoder sees (camera images are bilinearly resized, 128 -> 256)."""
    clip_weights: str | None = None
    """Local CLIP RN50 checkpoint (open_clip state dict or OpenAI ``RN50.pt``); None = ``pretrained="openai"``."""

    def __post_init__(self) -> None:
        from sgr.nn.encoders import encoder_class, encoder_names  # local: the registry imports this module

        check(self.name in encoder_names(), f"unknown encoder {self.name!r}; choose from {encoder_names()}")
        positive_int("encoder.image_size", self.image_size)
        stride = encoder_class(self.name).stride
        check(
            self.image_size >= stride,
            f"encoder.image_size (--encoder-size) must be at least {self.name}'s stride, {stride} pixels "
            f"(its dense map has image_size / {stride} cells a side), got {self.image_size}",
        )
        check(
            self.clip_weights is None or isinstance(self.clip_weights, str),
            f"encoder.clip_weights must be a path or None, got {self.clip_weights!r}",
        )


DEFAULT_HEAD: tuple[int, ...] = (512, 256)
"""Hidden sizes of the shared global action head (:class:`~sgr.policies.base.KeyframePolicy`)."""


@dataclass
class PolicyConfig:
    """A method's own settings (``model.policy``): the base of every method's configuration class.

    A subclass is a dataclass that validates itself, declared in its method's folder and named by its
    ``METHOD.config``; :meth:`preset` gives its sizes at each ``sgr.train --preset``."""

    def point_net(self) -> PointNetConfig | None:
        """The point network the method runs (the sampling plans and the point cache follow it); None: none."""
        return None

    def head_sizes(self) -> tuple[int, ...]:
        """Hidden sizes of the shared global action head, for a method that uses it."""
        return DEFAULT_HEAD

    @classmethod
    def preset(cls, name: str) -> PolicyConfig:
        """The method's settings at ``sgr.train --preset name`` (here: the class defaults)."""
        return cls()


@dataclass
class PointPolicyConfig(PolicyConfig):
    """The settings of a method with none of its own: the shared PointNeXt-S geometric branch and
    the global head's sizes (``sgr``, ``sgr-rgb-points``, ``pointnext-lfs``, ``pointnext-ulip``,
    ``densefusion``; the 2D methods read its proprioception width and head)."""

    pointnet: PointNetConfig = field(default_factory=PointNetConfig)

    def __post_init__(self) -> None:
        if isinstance(self.pointnet, dict):
            self.pointnet = PointNetConfig(**self.pointnet)
        check(
            isinstance(self.pointnet, PointNetConfig),
            f"model.policy.pointnet must be a PointNetConfig, got {self.pointnet!r}",
        )

    def point_net(self) -> PointNetConfig:
        return self.pointnet

    def head_sizes(self) -> tuple[int, ...]:
        return self.pointnet.head_mlps


_POLICY_CONFIGS: dict[str, type[PolicyConfig]] = {}
"""method name -> its configuration class, filled by :func:`register_policy_config`"""


def register_policy_config(method: str, cls: type[PolicyConfig]) -> None:
    """Record ``cls`` as ``method``'s configuration class (the method registry does, for every folder)."""
    if not (isinstance(cls, type) and issubclass(cls, PolicyConfig) and dataclasses.is_dataclass(cls)):
        raise ValueError(f"method {method!r}: its config must be a PolicyConfig dataclass, got {cls!r}")
    _POLICY_CONFIGS[method] = cls


def policy_config_class(method: str) -> type[PolicyConfig]:
    """The configuration class of ``method``: its folder's ``METHOD.config``, or :class:`PointPolicyConfig`
    for a method without one (and for a name no folder declares: the policy build refuses it)."""
    if method not in _POLICY_CONFIGS:
        providers.require("methods")  # discover the policy folders (sgr/__init__.py names the provider)
    return _POLICY_CONFIGS.get(method, PointPolicyConfig)


@dataclass
class ModelConfig:
    """The policy: method, its own settings, encoder, semantic branch, bounds and loss weights."""

    method: str = "sgr"
    """Method registry name (:mod:`sgr.policies`; checked when the policy is built, so that a
    configuration validates without importing every model)."""
    policy: PolicyConfig | None = None
    """The method's own settings, an instance of :func:`policy_config_class` of ``method`` (a dict is
    read as one; None: the class's defaults)."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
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
        check(
            self.pretrained_weights is None or isinstance(self.pretrained_weights, str),
            f"model.pretrained_weights must be a path or None, got {self.pretrained_weights!r}",
        )
        check(
            isinstance(self.method, str) and self.method != "",
            f"model.method must be a method name, got {self.method!r}",
        )
        cls = policy_config_class(self.method)
        if self.policy is None:
            self.policy = cls()
        elif isinstance(self.policy, dict):
            unknown = sorted(set(self.policy) - {f.name for f in dataclasses.fields(cls)})
            check(
                not unknown,
                f"model.policy: {self.method}'s {cls.__name__} has no field(s) {', '.join(unknown)}",
            )
            self.policy = cls(**self.policy)
        check(
            type(self.policy) is cls,
            f"model.policy is a {type(self.policy).__name__}; method {self.method!r} takes a {cls.__name__} "
            "(switch methods with ModelConfig.set_method, which takes the method's own settings too)",
        )
        positive_int("model.semantic_dim", self.semantic_dim)
        self.bounds = tuple(float(b) for b in self.bounds)
        check(
            len(self.bounds) == 6
            and all(math.isfinite(b) for b in self.bounds)
            and all(self.bounds[i] < self.bounds[i + 3] for i in range(3)),
            f"model.bounds must be (x0, y0, z0, x1, y1, z1) with x0 < x1 etc., got {self.bounds!r}",
        )
        for name in ("loss_trans", "loss_rot", "loss_open", "loss_collide"):
            v = getattr(self, name)
            check(isinstance(v, (int, float)) and v >= 0, f"model.{name} must be >= 0, got {v!r}")

    def point_net(self) -> PointNetConfig | None:
        """The point network configuration the method uses (sampling plans and caches follow it); None
        for a method without one."""
        return self.policy.point_net()

    def set_method(self, method: str, preset: str = "cpu") -> None:
        """Make this the configuration of ``method``, with that method's own settings at ``preset``."""
        self.method = method
        self.policy = policy_config_class(method).preset(preset)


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
            check(
                len(self.camera_size) == 2 and all(isinstance(v, int) and v > 0 for v in self.camera_size),
                f"data.camera_size must be (H, W) positive ints, got {self.camera_size!r}",
            )
            self.camera_size = (int(self.camera_size[0]), int(self.camera_size[1]))
        check(
            all(isinstance(c, str) and c for c in self.cameras) and len(set(self.cameras)) == len(self.cameras),
            f"data.cameras must be distinct names, got {self.cameras!r}",
        )
        positive_int("data.num_points", self.num_points)
        check(self.num_points >= 16, f"data.num_points must be >= 16, got {self.num_points!r}")
        check(
            isinstance(self.candidates_ratio, (int, float)) and self.candidates_ratio >= 1,
            f"data.candidates_ratio must be >= 1, got {self.candidates_ratio!r}",
        )
        positive_int("data.resamples", self.resamples)
        check(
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
    feat_drop: float = 0.0
    """Probability that a training sample's point-wise semantic features are all zeros, after the
    semantic branch's 1x1 conv and ReLU (the official SGR's ``feat_drop``, default 0 there too); only
    methods with a semantic branch (``sgr``, ``sgr-rgb-points``, ``sgrv2``, ``densefusion``) have it."""
    resample: bool = True
    """Pick one of the R cached FPS resamplings at random (else always the first)."""

    def __post_init__(self) -> None:
        check(self.translation >= 0, f"augment.translation must be >= 0, got {self.translation!r}")
        check(0 <= self.yaw_deg <= 180, f"augment.yaw_deg must be in [0, 180], got {self.yaw_deg!r}")
        check(
            0 <= self.yaw_step_deg <= 180,
            f"augment.yaw_step_deg must be in [0, 180], got {self.yaw_step_deg!r}",
        )
        probability("augment.color_drop", self.color_drop)
        probability("augment.feat_drop", self.feat_drop)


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
    precision: str = "fp32"
    """``fp32``, or ``bf16`` / ``fp16``: the encoders' products under ``torch.autocast``, weights,
    optimizer and checkpoints in float32 (:mod:`sgr.nn.precision`)."""
    compile: bool = False
    """run the policy's encoder under ``torch.compile`` (:mod:`sgr.nn.compiled`; eager where it cannot)"""

    def __post_init__(self) -> None:
        check(self.preset in PRESETS, f"unknown preset {self.preset!r}; choose from {PRESETS}")
        check(self.precision in PRECISIONS, f"train.precision must be one of {PRECISIONS}, got {self.precision!r}")
        positive_int("train.iters", self.iters)
        positive_int("train.batch_size", self.batch_size)
        check(
            isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0,
            f"train.lr must be a finite number > 0, got {self.lr!r}",
        )
        check(
            math.isfinite(self.weight_decay) and self.weight_decay >= 0,
            f"train.weight_decay must be a finite number >= 0, got {self.weight_decay!r}",
        )
        check(
            isinstance(self.warmup, int) and self.warmup >= 0,
            f"train.warmup must be >= 0, got {self.warmup!r}",
        )
        check(
            self.warmup < self.iters,
            f"train.warmup ({self.warmup}) must be below train.iters ({self.iters}): "
            "the learning rate would never leave its warm-up",
        )
        positive_int("train.save_every", self.save_every)
        positive_int("train.log_every", self.log_every)
        check(isinstance(self.seed, int), f"train.seed must be an integer, got {self.seed!r}")
        check(
            self.device in DEVICES or self.device.startswith("cuda:"),
            f"train.device must be one of {DEVICES} or cuda:N, got {self.device!r}",
        )


SCHEMA_VERSION = 3
"""The version of :class:`RunConfig`'s stored form. 1: stored without a version, before
``model.sgrv2.vote_radius`` (those runs pooled every vote); 2: the version recorded, every method's
section in every run (``model.pointnet``, ``model.peract``, ``model.sgrv2``); 3: the run's method's
own settings only, ``model.policy``. A change that reads old run files differently adds a version and
a step to :func:`migrate`."""

V2_SECTIONS = ("pointnet", "peract", "sgrv2")
"""``model``'s per-method sections of schema versions 1 and 2"""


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
    model = d.get("model")
    if version < 3 and isinstance(model, dict) and "policy" not in model:
        # every method's section -> the run's method's own: its section of the same name where it had one
        # (peract, sgrv2), else the shared point network; a field the method's class has and its old
        # section lacked (PerAct's head sizes, which v2 read from the point network's) comes from there
        sections = {k: model.pop(k) for k in V2_SECTIONS if k in model}
        method = model.get("method", "sgr")
        pointnet = sections.get("pointnet") or {}
        own = sections.get(method)
        if isinstance(own, dict):
            cls = policy_config_class(method)
            fields = {f.name for f in dataclasses.fields(cls)}
            model["policy"] = {**{k: v for k, v in pointnet.items() if k in fields and k != "pointnet"}, **own}
        else:
            model["policy"] = {"pointnet": pointnet} if pointnet else {}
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
        check(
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
        check(
            pn is None or min(pn.stage_sizes(self.data.num_points)) >= 1,
            f"data.num_points={self.data.num_points!r} is too small for strides {pn and pn.strides!r}",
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


@dataclass(frozen=True)
class PolicyInputs:
    """The shared part of a run's configuration that a model is built from, beside its own settings.

    A method's model is ``build(conf, inputs)``: ``conf`` is its ``model.policy`` (its folder's
    configuration class), ``inputs`` these fields, the same for every method. :meth:`of` reads them
    from a :class:`RunConfig`; a model never sees the rest of the run (datasets, optimiser, caches)."""

    cameras: tuple[str, ...]
    """the K cameras, in the order the model stacks them (``data.cameras``)"""
    camera_size: tuple[int, int] | None
    """(H, W) of the training images (``data.camera_size``; other sizes are resized to it)"""
    num_points: int
    """N, points per sample (``data.num_points``)"""
    candidates_ratio: float
    """FPS candidates per point at inference (``data.candidates_ratio``)"""
    bounds: tuple[float, ...]
    """the workspace box (``model.bounds``)"""
    encoder: EncoderConfig
    """the frozen 2D encoder (``model.encoder``)"""
    encoder_fingerprint: str
    """checksum of the encoder weights the training features came from (``model.encoder_fingerprint``)"""
    semantic_dim: int
    """C1 of the semantic branch (``model.semantic_dim``)"""
    language: bool
    """instruction grounding (``model.language``)"""
    pretrained_weights: str | None
    """a pretrained backbone's checkpoint (``model.pretrained_weights``)"""
    loss_trans: float
    loss_rot: float
    loss_open: float
    loss_collide: float
    augment: AugmentConfig
    """the augmentation (a model applies ``feat_drop`` and, for PerAct, its own world shift)"""
    precision: str = "fp32"
    """the autocast the encoder runs under (``train.precision``)"""

    @classmethod
    def of(cls, cfg: RunConfig) -> PolicyInputs:
        m, d = cfg.model, cfg.data
        return cls(
            cameras=tuple(d.cameras),
            camera_size=d.camera_size,
            num_points=d.num_points,
            candidates_ratio=d.candidates_ratio,
            bounds=tuple(m.bounds),
            encoder=m.encoder,
            encoder_fingerprint=m.encoder_fingerprint,
            semantic_dim=m.semantic_dim,
            language=m.language,
            pretrained_weights=m.pretrained_weights,
            loss_trans=m.loss_trans,
            loss_rot=m.loss_rot,
            loss_open=m.loss_open,
            loss_collide=m.loss_collide,
            augment=cfg.augment,
            precision=cfg.train.precision,
        )


def preset(name: str, method: str = "sgr") -> RunConfig:
    """The base configuration of a preset for ``method`` (its own settings: its class's ``preset(name)``).

    * ``smoke``: seconds on a laptop CPU - 256 points, batch 2, 20 steps, tiny caches.
    * ``cpu``: the CPU-sized run - 1024 points, batch 8, 2000 steps.
    * ``paper``: the paper's single-task sizes - 4096 points, batch 32, 40 000 steps
      (GPU; several datasets switch lr to 1e-3 and colour drop to 0.4 in the trainer).

    A method's own sizes follow the preset (``peract``'s grid: 16^3 smoke, 40^3 cpu, PerAct's 100^3
    paper; ``sgrv2``'s network: PointNeXt-S, or the official XL at paper).
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {PRESETS}")
    model = ModelConfig(method=method, policy=policy_config_class(method).preset(name))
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
