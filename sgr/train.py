"""Train any registered method on keyframe datasets: ``python -m sgr.train``.

    python -m sgr.train --dataset DS [DS ...] --method sgr --preset smoke|cpu|paper \\
        --iters N --save-every K --out RUN [--device auto] [--seed S]

Writes ``RUN/config.json`` (the resolved config), ``RUN/checkpoints/step_<8 digits>.pt``
(self-contained: config, normalisation, weights, optimizer, scheduler, RNG),
``RUN/metrics.jsonl`` (one JSON object per logged step: ``step``, ``loss``, ...),
TensorBoard events in ``RUN/tb`` and a progress bar. Rerunning with the same
``--out`` resumes from the newest checkpoint. Under ``torchrun`` the same command
trains data-parallel (gloo on CPU, NCCL on CUDA).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import random
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from sgr import interrupt
from sgr.checkpoint import (
    CKPT_DIR,
    CheckpointError,
    checkpoint_paths,
    newest_readable,
    save_checkpoint,
    set_rng_state,
)
from sgr.config import PRESETS, RunConfig, preset
from sgr.data import (
    DatasetError,
    SGRDataset,
    StepSampler,
    cache_fingerprint,
    collate,
    dataset_info,
    ensure_caches,
)
from sgr.encoders import EncoderUnavailable, build_encoder, encoder_names
from sgr.identity import differences, flatten
from sgr.methods import WeightsUnavailable, build_policy, check_weights, get_method, method_names


class UserError(RuntimeError):
    """Bad input; reported as one line, exit status 2."""


# =========================================================================== distributed
@dataclasses.dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device_kind: str) -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    backend = "nccl" if device_kind == "cuda" else "gloo"
    dist.init_process_group(backend=backend)
    return Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def barrier(d: Dist) -> None:
    if d.world > 1:
        import torch.distributed as dist

        dist.barrier()


def resolve_device(name: str, d: Dist) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UserError(f"--device {name}: CUDA is not available on this machine")
        if name == "cuda":
            return torch.device("cuda", d.local_rank)
    return torch.device(name)


# =========================================================================== config from arguments
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sgr.train", description=__doc__.splitlines()[0])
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
    ap.add_argument("--lr", type=float, help="default 3e-4 single-task, 1e-3 multi-task and for the cpu preset")
    ap.add_argument("--points", type=int, help="points per sample (default: the preset's)")
    ap.add_argument(
        "--encoder",
        default=None,
        help=f"frozen 2D encoder: {', '.join(encoder_names())} (default effnet-lite0)",
    )
    ap.add_argument("--encoder-size", type=int, help="encoder input side (default 256)")
    ap.add_argument("--clip-weights", help="local CLIP RN50 checkpoint for --encoder clip-rn50")
    ap.add_argument("--weights", help="local pretrained checkpoint of the method's backbone (r3m, pointnext-ulip)")
    ap.add_argument("--voxels", type=int, help="peract: voxels per side of the grid (default: the preset's)")
    ap.add_argument(
        "--language",
        choices=("auto", "on", "off"),
        default="auto",
        help="instruction grounding; auto = on for multi-task or varying instructions",
    )
    ap.add_argument(
        "--grounding",
        choices=("on", "off"),
        default=None,
        help="sgrv2: the grounding attention (model.sgrv2.grounding; default off; other methods have none)",
    )
    ap.add_argument("--color-drop", type=float, help="default 0.2 single, 0.4 multi, 0 generalization tasks")
    ap.add_argument(
        "--yaw",
        type=float,
        help="yaw augmentation range, +- degrees about the keyframe in 5 degree "
        "steps (default 45, 0 for generalization tasks)",
    )
    ap.add_argument("--cameras", nargs="+", help="camera names (default: every camera the datasets record)")
    ap.add_argument(
        "--bounds",
        nargs=6,
        type=float,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="workspace box in metres (default: meta.json 'workspace_bounds', else the built-in box)",
    )
    ap.add_argument("--workers", type=int, help="DataLoader workers")
    ap.add_argument("--log-every", type=int)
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
    language: str = "auto"
    grounding: str | None = None
    color_drop: float | None = None
    yaw: float | None = None
    cameras: tuple[str, ...] | None = None
    bounds: tuple[float, ...] | None = None
    workers: int | None = None
    log_every: int | None = None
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
        if not self.dataset:
            raise UserError("give at least one --dataset")
        if self.preset not in PRESETS:
            raise UserError(f"--preset {self.preset!r}: choose from {', '.join(PRESETS)}")
        if self.language not in ("auto", "on", "off"):
            raise UserError(f"--language {self.language!r}: choose from auto, on, off")
        if self.grounding not in (None, "on", "off"):
            raise UserError(f"--grounding {self.grounding!r}: choose on or off")
        if self.bounds is not None and len(self.bounds) != 6:
            raise UserError(f"--bounds takes 6 numbers (X0 Y0 Z0 X1 Y1 Z1), got {len(self.bounds)}")
        # numbers are checked where they land, in the RunConfig (their messages name the field)

    @classmethod
    def parse(cls, argv: Sequence[str] | None = None) -> TrainArgs:
        """The command line's arguments (``argparse`` exits with its usage on a malformed one)."""
        return cls(**vars(build_parser().parse_args(argv)))


def config_from_args(a: TrainArgs) -> RunConfig:
    """The resolved run configuration (preset + overrides + data-dependent defaults)."""
    cfg = preset(a.preset)
    infos = [dataset_info(d) for d in a.dataset]
    multi = len(infos) > 1
    generalization = any(i.has_target_attributes for i in infos) and not multi and infos[0].distinct_instructions > 1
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
        metas = {tuple(i.workspace_bounds) for i in infos if i.workspace_bounds}
        if len(metas) > 1:
            raise UserError(f"the datasets' meta.json give different workspace_bounds {sorted(metas)}; pass --bounds")
        if metas:
            m.bounds = metas.pop()
    if a.points is not None:
        if a.points < 1:
            raise UserError(f"--points {a.points}: must be at least 1")
        d.num_points = a.points
    if a.workers is not None:
        d.num_workers = a.workers
    d.seed = a.seed
    m.method = get_method(a.method).name  # an unknown name: ValueError naming the choices
    if a.encoder:
        m.encoder.name = a.encoder
    if a.encoder_size:
        m.encoder.image_size = a.encoder_size
    if a.clip_weights:
        m.encoder.clip_weights = a.clip_weights
    if a.weights:
        m.pretrained_weights = a.weights
    if a.voxels:
        m.peract.voxel_size = a.voxels
    if a.language == "auto":
        m.language = multi or any(i.distinct_instructions > 1 for i in infos)
    else:
        m.language = a.language == "on"
    if a.grounding is not None:
        m.sgrv2.grounding = a.grounding == "on"
    aug.color_drop = a.color_drop if a.color_drop is not None else (0.4 if multi else 0.0 if generalization else 0.2)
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
    # re-validate everything after the edits
    return RunConfig.from_dict(cfg.to_dict())


# =========================================================================== checkpoints
def lr_lambda(warmup: int, total: int):
    """Linear warm-up to 1 over ``warmup`` steps, then cosine decay to 0 at ``total``."""

    def f(step: int) -> float:
        if warmup > 0 and step < warmup:
            return (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    return f


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop records after ``step`` (logged by an interrupted run past its last checkpoint)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if int(json.loads(line)["step"]) <= step:
                keep.append(line)
        except (ValueError, KeyError, TypeError):
            continue
    tmp = interrupt.scratch(path.with_name(f".{path.name}.tmp-{os.getpid()}"))
    tmp.write_text("".join(ln + "\n" for ln in keep))
    interrupt.commit(tmp, path)


def _to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


# =========================================================================== training
def train(
    cfg: RunConfig,
    run: Path,
    *,
    resume_state: dict[str, Any] | None = None,
    progress: bool = True,
    dist_info: Dist | None = None,
) -> dict[str, Any]:
    """Run (or continue) training; returns {'step', 'loss', 'checkpoint'}."""
    from torch.utils.data import DataLoader
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    dd = dist_info or Dist()
    device = resolve_device(cfg.train.device, dd)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    spec = get_method(cfg.model.method)
    check_weights(cfg)
    run.mkdir(parents=True, exist_ok=True)
    enc_cfg = cfg.model.encoder

    def make_encoder():
        enc = build_encoder(enc_cfg.name, enc_cfg.image_size, enc_cfg.clip_weights)
        return enc.to(device)

    # caches: rank 0 builds, the others wait and then only read
    caches = None
    if dd.main:
        caches = ensure_caches(cfg.data.datasets, cfg, spec, make_encoder, build=True, progress=progress)
    barrier(dd)
    if not dd.main:
        caches = ensure_caches(cfg.data.datasets, cfg, spec, make_encoder, build=False)
    fingerprint = cache_fingerprint(caches)
    if resume_state is None and fingerprint:
        cfg.model.encoder_fingerprint = fingerprint
    elif resume_state is not None and fingerprint and cfg.model.encoder_fingerprint not in ("", fingerprint):
        raise UserError(
            f"the feature caches now come from other encoder weights ({fingerprint}) than the run "
            f"was trained with ({cfg.model.encoder_fingerprint})"
        )

    torch.manual_seed(cfg.train.seed)
    np.random.seed(cfg.train.seed % (2**32))
    random.seed(cfg.train.seed)
    dataset = SGRDataset(cfg.data.datasets, caches, cfg, spec, training=True)
    if cfg.data.camera_size is None:  # recorded for predict_action (other image sizes are resized to it)
        cfg.data.camera_size = tuple(int(v) for v in dataset.image_hw)
    policy = build_policy(cfg)
    if resume_state is None:
        mean, std = dataset.proprio_stats()
        policy.set_proprio_stats(torch.from_numpy(mean), torch.from_numpy(std))
    else:
        policy.load_checkpoint_state(resume_state["model"])
    policy.to(device)
    params = policy.trainable_parameters()
    opt = torch.optim.AdamW(params, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg.train.warmup, cfg.train.iters))
    start = 0
    if resume_state is not None:
        opt.load_state_dict(resume_state["optimizer"])
        sched.load_state_dict(resume_state["scheduler"])
        start = int(resume_state["step"])
        set_rng_state(resume_state["rng"])
    model: torch.nn.Module = policy
    if dd.world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        model = DDP(policy, device_ids=[device.index] if device.type == "cuda" else None)

    if dd.main:
        (run / "config.json").write_text(cfg.to_json() + "\n")
    total = cfg.train.iters
    sampler = StepSampler(dataset.sizes, cfg.train.batch_size, cfg.train.seed, start, total, dd.rank, dd.world)
    loader = DataLoader(
        dataset,
        batch_sampler=sampler,
        collate_fn=collate,
        num_workers=cfg.data.num_workers,
        persistent_workers=False,
        pin_memory=device.type == "cuda",
    )
    if dd.main and start > 0:
        _truncate_metrics(run / "metrics.jsonl", start)
    writer = SummaryWriter(str(run / "tb"), purge_step=start + 1 if start else None) if dd.main else None
    metrics = open(run / "metrics.jsonl", "a") if dd.main else None
    bar = tqdm(
        total=total,
        initial=start,
        desc=f"{cfg.model.method}",
        disable=not (progress and dd.main),
        dynamic_ncols=True,
    )
    last_loss, last_ckpt, step = float("nan"), None, start
    policy.train()
    t0 = time.perf_counter()
    try:
        for step, batch in enumerate(loader, start=start + 1):
            batch = _to_device(batch, device)
            loss, logs = model(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            last_loss = logs["loss"]
            if step % cfg.train.log_every == 0 or step == total:
                if dd.world > 1:
                    import torch.distributed as dist

                    t = torch.tensor([logs["loss"]], dtype=torch.float64, device=device)
                    dist.all_reduce(t)
                    logs["loss"] = float(t) / dd.world
                if dd.main:
                    rec = {
                        "step": step,
                        **{k: round(v, 6) for k, v in logs.items()},
                        "lr": sched.get_last_lr()[0],
                        "time_s": round(time.perf_counter() - t0, 3),
                    }
                    metrics.write(json.dumps(rec) + "\n")
                    metrics.flush()
                    for k, v in logs.items():
                        writer.add_scalar(f"train/{k}", v, step)
                    writer.add_scalar("train/lr", rec["lr"], step)
                    bar.set_postfix(loss=f"{logs['loss']:.4f}")
            bar.update(1)
            if dd.main and (step % cfg.train.save_every == 0 or step == total):
                last_ckpt = save_checkpoint(run, step, cfg, policy, opt, sched)
    finally:
        bar.close()
        if writer is not None:
            writer.close()
        if metrics is not None:
            metrics.close()
    barrier(dd)
    return {"step": step, "loss": last_loss, "checkpoint": str(last_ckpt) if last_ckpt else None}


#: Settings that may differ between a run and its resumption: length, bookkeeping, where it runs.
RESUMABLE_CHANGES = frozenset(
    {
        "train.iters",
        "train.warmup",
        "train.save_every",
        "train.log_every",
        "train.device",
        "data.num_workers",
        "model.encoder_fingerprint",
        "data.camera_size",
    }
)


def identity_difference(saved: RunConfig, fresh: RunConfig) -> list[str]:
    """``'key: run value -> this command's value'`` for every setting that makes ``fresh`` another run."""
    a, b = flatten(saved.to_dict()), flatten(fresh.to_dict())
    return differences(a, b, sorted(set(a) | set(b)), ignore=RESUMABLE_CHANGES)


def _resume_config(saved: dict[str, Any], a: TrainArgs, fresh: RunConfig, run: Path) -> RunConfig:
    """The saved config with the overrides that may change on resume (length, bookkeeping, device);
    :class:`UserError` when the command describes another run."""
    cfg = RunConfig.from_dict(saved)
    diff = identity_difference(cfg, fresh)
    if diff:
        more = f"; and {len(diff) - 3} more" if len(diff) > 3 else ""
        raise UserError(
            f"--out {run} holds another run ({'; '.join(diff[:3])}{more}); pass a new --out, or "
            "--overwrite to discard it"
        )
    if a.iters is not None:
        cfg.train.iters = a.iters
    if a.save_every is not None:
        cfg.train.save_every = a.save_every
    if a.log_every is not None:
        cfg.train.log_every = a.log_every
    if a.workers is not None:
        cfg.data.num_workers = a.workers
    cfg.train.device = a.device
    return RunConfig.from_dict(cfg.to_dict())


def run(a: TrainArgs) -> dict[str, Any]:
    """Train (or resume, or find finished) the run ``a`` describes; returns ``{'step', 'loss',
    'checkpoint'}`` (``loss`` None when the run had already reached ``iters``). Bad input raises
    :class:`UserError`, :class:`DatasetError`, :class:`EncoderUnavailable`,
    :class:`WeightsUnavailable` or :class:`CheckpointError`, each with a one-line message."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    if a.threads:
        torch.set_num_threads(a.threads)
    dd = Dist()
    try:
        try:
            fresh = config_from_args(a)
        except ValueError as e:
            raise UserError(str(e)) from e
        out_dir = Path(a.out)
        if out_dir.exists() and not out_dir.is_dir():
            raise UserError(f"--out {out_dir} is a file; pass a directory")
        if a.overwrite and out_dir.is_dir():
            shutil.rmtree(out_dir)
        newest = newest_readable(out_dir) if checkpoint_paths(out_dir) else None
        if checkpoint_paths(out_dir) and newest is None:
            raise UserError(
                f"no readable checkpoint in {out_dir / CKPT_DIR}; pass a new --out (or delete the directory)"
            )
        resume_state = newest[2] if newest else None
        cfg = _resume_config(resume_state["config"], a, fresh, out_dir) if resume_state else fresh
        dd = init_distributed("cuda" if resolve_device(cfg.train.device, Dist()).type == "cuda" else "cpu")
        if newest and dd.main:
            print(f"resuming from {newest[1]} (step {newest[0]})", file=sys.stderr)
        if resume_state is not None and int(resume_state["step"]) >= cfg.train.iters:
            if dd.main:
                print(f"done: step {resume_state['step']} already reached --iters {cfg.train.iters}")
            return {"step": int(resume_state["step"]), "loss": None, "checkpoint": str(newest[1])}
        result = train(cfg, out_dir, resume_state=resume_state, progress=not a.no_progress, dist_info=dd)
        if dd.main:
            print(f"done: step {result['step']} loss {result['loss']:.4f} checkpoint {result['checkpoint']}")
        return result
    finally:
        if dd.world > 1:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()


#: the errors :func:`run` reports as one line (exit status 2 on the command line)
USER_ERRORS = (UserError, DatasetError, EncoderUnavailable, WeightsUnavailable, CheckpointError)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        run(TrainArgs.parse(argv))
        return 0
    except USER_ERRORS as e:
        if int(os.environ.get("RANK", "0")) == 0:
            print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(interrupt.run_main(main, "sgr.train"))
