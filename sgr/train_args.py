"""What ``python -m sgr.train`` takes: its parser, :class:`TrainArgs` (the same, typed) and the
resolved :class:`~sgr.config.RunConfig` they give, fresh or for a resumed run."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sgr.config import PRESETS, RunConfig, preset
from sgr.data.files import dataset_info
from sgr.nn.encoders import encoder_names
from sgr.nn.precision import PRECISIONS
from sgr.policies import get_method, method_names
from sgr.policies.sgrv2.configuration_sgrv2 import ROTATION_POOLS
from sgr.utils.cli import UserError, finite_float, nonnegative_float, positive_int
from sgr.utils.identity import differences, flatten


def _semantic_methods() -> str:
    """The registered methods with SGR's semantic branch (the ones ``--feat-drop`` is for), comma-separated."""
    return ", ".join(n for n in method_names() if get_method(n).semantic_branch)


def _train_options() -> dict[str, dict[str, Any]]:
    """The trainer flags that commands which train (``eval.protocol``) pass on, declared once."""
    return {
        "encoder": dict(default=None, help=f"frozen 2D encoder: {', '.join(encoder_names())} (default effnet-lite0)"),
        "encoder-size": dict(
            type=positive_int,
            help="the frozen encoder's input side (default 256; its dense map is a stride-32 grid of it: 8 x 8 "
            "at 256, 16 x 16 at 512)",
        ),
        "clip-weights": dict(help="local CLIP RN50 checkpoint for --encoder clip-rn50"),
        "weights": dict(help="local pretrained checkpoint of the method's backbone (r3m, pointnext-ulip)"),
        "grounding": dict(
            choices=("auto", "on", "off"),
            default="auto",
            help="sgrv2: the grounding attention and relational offset (model.policy.grounding); auto = on "
            "where the instruction names what the action is relative to (meta.json's relational, "
            "SlideBlockToColorTarget), with language on and the object's position recorded; other methods have none",
        ),
        "rotation-pool": dict(
            choices=ROTATION_POOLS,
            help="sgrv2: pool rotation, gripper and collision by a learned weight (the official code's, the "
            "default) or by nearness to the target position (model.policy.rotation_pool); other methods have none",
        ),
        "loss-rot": dict(
            type=nonnegative_float,
            help="weight of the rotation cross-entropy beside the translation's L1 x 300 (model.loss_rot; "
            "default 1, the papers', or in eval.protocol the preset's)",
        ),
        "color-drop": dict(
            type=finite_float,
            help="probability that a sample's colours are all zeros "
            "(default 0.2 single, 0.4 multi, 0 generalization tasks)",
        ),
        "feat-drop": dict(
            type=finite_float,
            help="probability that a training sample's semantic point features are all zeros (augment.feat_drop, "
            f"the official SGR's feat_drop; default 0); for methods with a semantic branch: {_semantic_methods()}",
        ),
        "precision": dict(
            choices=PRECISIONS,
            help="fp32 (default), or bf16 / fp16: the encoders' matrix products under torch.autocast, weights, "
            "optimizer and checkpoints in float32 (train.precision); bf16 pays on GPUs and on CPUs with bf16 "
            "units (avx512_bf16, amx_bf16)",
        ),
        "compile": dict(
            action="store_true",
            default=None,
            help="run the policy's encoder under torch.compile (train.compile): the first step compiles "
            "(about a minute on a 2-core CPU), later ones are faster; eager, with one line, where it cannot",
        ),
        "yaw": dict(
            type=finite_float,
            help="yaw augmentation range, +- degrees about the keyframe in 5 degree "
            "steps (default 45, 0 for generalization tasks)",
        ),
    }


def add_train_options(ap: argparse.ArgumentParser, *names: str) -> None:
    """Add the trainer's flags ``names`` (``"encoder"``, ``"encoder-size"``, ``"clip-weights"``, ``"weights"``,
    ``"grounding"``, ``"rotation-pool"``, ``"loss-rot"``, ``"color-drop"``, ``"feat-drop"``, ``"yaw"``,
    ``"precision"``) to ``ap``, as
    ``sgr.train`` declares them."""
    options = _train_options()
    for name in names:
        ap.add_argument(f"--{name}", **options[name])


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m sgr.train", description="Train any registered method on keyframe datasets."
    )
    ap.add_argument(
        "--dataset", nargs="+", required=True, metavar="DS", help="dataset directories (several = multi-task)"
    )
    ap.add_argument("--method", default="sgr", help=f"one of {', '.join(method_names())}")
    ap.add_argument("--preset", default="cpu", choices=PRESETS)
    ap.add_argument("--iters", type=int, help="total optimizer steps (default: the preset's)")
    ap.add_argument("--save-every", type=int, help="checkpoint every K steps (default: the preset's)")
    ap.add_argument(
        "--warmup",
        type=int,
        help="linear warm-up steps before the cosine decay (default: the preset's, at most a tenth of the iterations)",
    )
    ap.add_argument("--out", required=True, help="run directory")
    ap.add_argument(
        "--overwrite",
        action="store_true",
        help="discard what --out holds and start again (default: resume the same run, refuse another)",
    )
    ap.add_argument("--device", default="auto", help="auto (cuda if available), cpu, cuda, cuda:N")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--lr", type=finite_float, help="default 3e-4 single-task, 1e-3 multi-task and for the cpu preset")
    ap.add_argument("--points", type=int, help="points per sample (default: the preset's)")
    add_train_options(ap, "encoder", "encoder-size", "clip-weights", "weights")
    ap.add_argument("--voxels", type=int, help="peract: voxels per side of the grid (default: the preset's)")
    ap.add_argument(
        "--policy",
        nargs="+",
        default=(),
        metavar="FIELD=VALUE",
        help="set a field of the method's own configuration (model.policy; dotted for a nested one: "
        "pointnet.width=64, head_dim=256); VALUE is read as JSON, else as text",
    )
    ap.add_argument(
        "--language",
        choices=("auto", "on", "off"),
        default="auto",
        help="instruction grounding; auto = on for multi-task or varying instructions",
    )
    add_train_options(ap, "grounding", "rotation-pool", "loss-rot")
    ap.add_argument(
        "--vote-radius",
        type=finite_float,
        metavar="M",
        help="sgrv2, at inference: pool the translation votes within M metres of their heaviest mode "
        "(model.policy.vote_radius, default 0.06); 0 = the mean of every vote, as the official code",
    )
    add_train_options(ap, "color-drop", "feat-drop", "yaw")
    ap.add_argument("--cameras", nargs="+", help="camera names (default: every camera the datasets record)")
    ap.add_argument(
        "--bounds",
        nargs=6,
        type=finite_float,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="workspace box in metres (default: meta.json 'workspace_bounds', else the built-in box)",
    )
    ap.add_argument("--workers", type=int, help="DataLoader workers")
    ap.add_argument("--log-every", type=int)
    add_train_options(ap, "precision", "compile")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


@dataclasses.dataclass
class TrainArgs:
    """What ``python -m sgr.train`` takes, typed: one field per flag (``--save-every`` is
    ``save_every``), ``None`` for "the preset's, or the data's, value". :func:`run` trains from
    it; ``eval.protocol`` calls it so. Checked on construction (:class:`UserError`)."""

    dataset: tuple[str, ...]
    out: str
    method: str = "sgr"
    preset: str = "cpu"
    iters: int | None = None
    save_every: int | None = None
    warmup: int | None = None
    overwrite: bool = False
    device: str = "auto"
    seed: int = 0
    batch_size: int | None = None
    lr: float | None = None
    points: int | None = None
    encoder: str | None = None
    encoder_size: int | None = None
    clip_weights: str | None = None
    weights: str | None = None
    voxels: int | None = None
    policy: tuple[str, ...] = ()
    language: str = "auto"
    grounding: str = "auto"
    rotation_pool: str | None = None
    loss_rot: float | None = None
    vote_radius: float | None = None
    color_drop: float | None = None
    feat_drop: float | None = None
    yaw: float | None = None
    cameras: tuple[str, ...] | None = None
    bounds: tuple[float, ...] | None = None
    workers: int | None = None
    log_every: int | None = None
    precision: str | None = None
    compile: bool | None = None
    threads: int = 0
    no_progress: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.dataset, (str, os.PathLike)):
            self.dataset = (self.dataset,)
        self.dataset = tuple(str(d) for d in self.dataset)
        self.out = str(self.out)
        if self.cameras is not None:
            self.cameras = tuple(self.cameras)
        if self.bounds is not None:
            self.bounds = tuple(float(b) for b in self.bounds)
        self.policy = tuple(self.policy or ())
        malformed = [p for p in self.policy if "=" not in p or not p.split("=", 1)[0]]
        if malformed:
            raise UserError(f"--policy {' '.join(malformed)}: give FIELD=VALUE (for example pointnet.width=64)")
        if not self.dataset:
            raise UserError("give at least one --dataset")
        resolved = [str(Path(d).resolve()) for d in self.dataset]
        twice = sorted({d for d, r in zip(self.dataset, resolved) if resolved.count(r) > 1})
        if twice:
            raise UserError(
                f"--dataset {' '.join(twice)}: the same dataset given twice would train on it twice as often; "
                "give each dataset once"
            )
        if not isinstance(self.seed, int) or self.seed < 0:
            raise UserError(f"--seed {self.seed}: a training seed is an integer >= 0")
        if self.preset not in PRESETS:
            raise UserError(f"--preset {self.preset!r}: choose from {', '.join(PRESETS)}")
        if self.language not in ("auto", "on", "off"):
            raise UserError(f"--language {self.language!r}: choose from auto, on, off")
        if self.grounding not in ("auto", "on", "off"):
            raise UserError(f"--grounding {self.grounding!r}: choose from auto, on, off")
        if self.bounds is not None and len(self.bounds) != 6:
            raise UserError(f"--bounds takes 6 numbers (X0 Y0 Z0 X1 Y1 Z1), got {len(self.bounds)}")
        # numbers are checked where they land, in the RunConfig (their messages name the field)

    @classmethod
    def parse(cls, argv: Sequence[str] | None = None) -> TrainArgs:
        """The command line's arguments (``argparse`` exits with its usage on a malformed one)."""
        return cls(**vars(build_parser().parse_args(argv)))


def config_from_args(a: TrainArgs) -> RunConfig:
    """The resolved run configuration (preset + overrides + data-dependent defaults)."""
    cfg = preset(a.preset, get_method(a.method).name)  # an unknown name: ValueError naming the choices
    infos = [dataset_info(d) for d in a.dataset]
    multi = len(infos) > 1
    # a generalization dataset names one of several target attributes (ReachTarget's colours): its
    # colours decide the task and its keyframes' yaw is fixed, so no colour drop and no yaw. A household
    # task names one object ("phone") in several phrasings and trains as single-task: colour drop 0.2,
    # yaw +-45 (the official SGR's aug_rpy).
    generalization = not multi and infos[0].target_attributes > 1
    m, d, aug, t = cfg.model, cfg.data, cfg.augment, cfg.train
    d.datasets = tuple(str(i.path) for i in infos)
    if a.cameras:
        d.cameras = tuple(a.cameras)
    else:
        recorded = {tuple(i.cameras) for i in infos}
        if len(recorded) > 1 or not next(iter(recorded)):
            raise UserError(f"the datasets record different or no cameras {sorted(recorded)}; pass --cameras")
        d.cameras = recorded.pop()
    if a.bounds:
        m.bounds = tuple(a.bounds)
    else:
        metas = [i.workspace_bounds for i in infos if i.workspace_bounds]
        if metas:  # several tasks' boxes (multi-task): the smallest box holding every one of them
            lo, hi = np.min([b[:3] for b in metas], 0), np.max([b[3:] for b in metas], 0)
            m.bounds = tuple(float(v) for v in (*lo, *hi))
    if a.points is not None:
        if a.points < 1:
            raise UserError(f"--points {a.points}: must be at least 1")
        pixels = min(len(d.cameras) * i.camera_size[0] * i.camera_size[1] for i in infos)
        if a.points > pixels:  # each point is a pixel of a camera: more cannot be drawn (and once ran out of memory)
            raise UserError(
                f"--points {a.points}: more than the {pixels:,} pixels of the datasets' {len(d.cameras)} camera(s) "
                f"of {infos[0].camera_size[0]}x{infos[0].camera_size[1]}; pass at most {pixels}"
            )
        d.num_points = a.points
    if a.workers is not None:
        d.num_workers = a.workers
    d.seed = a.seed
    if a.encoder:
        m.encoder.name = a.encoder
    if a.encoder_size:
        m.encoder.image_size = a.encoder_size
    if a.clip_weights:
        m.encoder.clip_weights = a.clip_weights
    if a.weights:
        m.pretrained_weights = a.weights
    own = m.policy  # the method's own settings: the options below reach the methods that have them
    if a.voxels and hasattr(own, "voxel_size"):
        own.voxel_size = a.voxels
    if a.language == "auto":
        m.language = multi or any(i.distinct_instructions > 1 for i in infos)
    else:
        m.language = a.language == "on"
    if a.grounding == "auto":
        # on where the instruction names what the action is relative to (the task's RELATIONAL:
        # SlideBlockToColorTarget, 62.5% seen with it, 0% without) and every sample records where
        # that object is; off where the named object is the one reached (ReachTarget 83.3% with
        # it, 95.8% without; ReachShape 83.3% / 87.5%: docs/results.md, "The generalization tasks")
        grounding = m.language and all(i.has_ground_pos and i.relational for i in infos)
    else:
        grounding = a.grounding == "on"
    if hasattr(own, "grounding"):
        own.grounding = grounding
    if a.rotation_pool is not None and hasattr(own, "rotation_pool"):
        own.rotation_pool = a.rotation_pool
    if a.vote_radius is not None and hasattr(own, "vote_radius"):
        own.vote_radius = a.vote_radius
    for item in a.policy:
        set_policy_field(own, m.method, item)
    if a.loss_rot is not None:
        m.loss_rot = a.loss_rot
    aug.color_drop = a.color_drop if a.color_drop is not None else (0.4 if multi else 0.0 if generalization else 0.2)
    if a.feat_drop:
        if not get_method(m.method).semantic_branch:
            raise UserError(
                f"--feat-drop: {m.method} has no semantic branch to drop; the methods with one: {_semantic_methods()}"
            )
        aug.feat_drop = a.feat_drop
    aug.yaw_deg = a.yaw if a.yaw is not None else (0.0 if generalization else aug.yaw_deg)
    # 1e-3 for multi-task runs (the paper) and for the short cpu preset (600 SGRv2 steps on ReachShape:
    # held-out median error 2.5 cm at 1e-3; 3e-4 was still at 6.8 cm on its training batches at step 280)
    t.lr = a.lr if a.lr is not None else (1e-3 if (multi or a.preset == "cpu") else 3e-4)
    if a.iters is not None:
        t.iters = a.iters
    t.warmup = a.warmup if a.warmup is not None else min(t.warmup, t.iters // 10)
    if a.save_every is not None:
        t.save_every = a.save_every
    if a.batch_size is not None:
        t.batch_size = a.batch_size
    if a.log_every is not None:
        t.log_every = a.log_every
    t.seed, t.device = a.seed, a.device
    t.precision = a.precision or "fp32"
    t.compile = bool(a.compile)
    # re-validate everything after the edits
    return RunConfig.from_dict(cfg.to_dict())


def set_policy_field(own: Any, method: str, item: str) -> None:
    """``--policy FIELD=VALUE``: set a field of the method's own configuration (dotted: a nested one),
    the value read as JSON where it parses (numbers, true/false, lists), else as text; :class:`UserError`
    naming the fields for one the configuration has not. Validated with the rest of the run config."""
    path, _, text = item.partition("=")
    try:
        value = json.loads(text)
    except ValueError:
        value = text
    target, names = own, path.split(".")
    for depth, name in enumerate(names):
        fields = [f.name for f in dataclasses.fields(target)] if dataclasses.is_dataclass(target) else []
        if name not in fields:
            where = ".".join(names[:depth]) or type(own).__name__
            raise UserError(
                f"--policy {item}: {method}'s {where} has no field {name!r}; its fields: {', '.join(fields) or 'none'}"
            )
        if depth < len(names) - 1:
            target = getattr(target, name)
    setattr(target, names[-1], value)


RESUMABLE_CHANGES = frozenset(
    {
        "train.iters",
        "train.warmup",
        "train.save_every",
        "train.log_every",
        "train.device",
        "train.compile",  # the same computation, to float rounding
        "data.num_workers",
        "model.encoder_fingerprint",
        "data.camera_size",
        "model.policy.vote_radius",  # sgrv2's, inference only
    }
)


def dataset_identity(path: str | os.PathLike) -> str | None:
    """What a dataset is, wherever it lies: a hash of its ``meta.json`` (its task, demos' fingerprint,
    sampling, cameras, sample count) and the size of its samples file; None when it has none."""
    import hashlib

    from sgr.data import keys

    d = Path(path)
    try:
        meta = (d / keys.META_FILE).read_bytes()
        size = (d / keys.SAMPLES_FILE).stat().st_size
    except OSError:
        return None
    return hashlib.sha256(meta + str(size).encode()).hexdigest()


def same_datasets(saved: Sequence[str], fresh: Sequence[str]) -> bool:
    """The same datasets in the same order, by path or, for a run copied or moved with them, by content."""
    if list(saved) == list(fresh):
        return True
    if len(saved) != len(fresh):
        return False
    return all((ida := dataset_identity(a)) is not None and ida == dataset_identity(b) for a, b in zip(saved, fresh))


def identity_difference(saved: RunConfig, fresh: RunConfig) -> list[str]:
    """``'key: run value -> this command's value'`` for every setting that makes ``fresh`` another run.
    Datasets are the same when their contents are (:func:`same_datasets`), wherever they lie."""
    a, b = flatten(saved.to_dict()), flatten(fresh.to_dict())
    ignore = set(RESUMABLE_CHANGES)
    if same_datasets(saved.data.datasets, fresh.data.datasets):
        ignore.add("data.datasets")
    return differences(a, b, sorted(set(a) | set(b)), ignore=ignore)


def resume_config(saved: dict[str, Any], a: TrainArgs, fresh: RunConfig, run: Path) -> RunConfig:
    """The saved config with the overrides that may change on resume (length, bookkeeping, device);
    :class:`UserError` when the command describes another run."""
    cfg = RunConfig.from_stored(saved)
    diff = identity_difference(cfg, fresh)
    if diff:
        more = f"; and {len(diff) - 3} more" if len(diff) > 3 else ""
        raise UserError(
            f"--out {run} holds another run ({'; '.join(diff[:3])}{more}); pass a new --out, or "
            "--overwrite to discard it"
        )
    cfg.data.datasets = fresh.data.datasets  # where they lie now (a copied or moved run)
    if a.iters is not None:
        cfg.train.iters = a.iters
    if a.save_every is not None:
        cfg.train.save_every = a.save_every
    if a.log_every is not None:
        cfg.train.log_every = a.log_every
    if a.workers is not None:
        cfg.data.num_workers = a.workers
    if a.vote_radius is not None and hasattr(cfg.model.policy, "vote_radius"):
        cfg.model.policy.vote_radius = a.vote_radius
    cfg.train.device = a.device
    cfg.train.compile = bool(a.compile)
    return RunConfig.from_dict(cfg.to_dict())
