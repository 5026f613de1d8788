"""Train any registered method on keyframe datasets: ``python -m sgr.train``.

    python -m sgr.train --dataset DS [DS ...] --method sgr --preset smoke|cpu|paper \\
        --iters N --save-every K --out RUN [--device auto] [--seed S]

Writes ``RUN/config.json`` (the resolved config), ``RUN/checkpoints/step_<8 digits>.pt``
(self-contained: config, normalisation, weights, optimizer, scheduler, RNG),
``RUN/metrics.jsonl`` (one JSON object per logged step: ``step``, ``loss``, ...),
TensorBoard events in ``RUN/tb`` and a progress bar. Rerunning with the same
``--out`` resumes from the newest checkpoint. Under ``torchrun`` the same command
trains data-parallel (gloo on CPU, NCCL on CUDA).

The arguments and the configuration they resolve to are in :mod:`sgr.train_args`
(:class:`TrainArgs`: the command line typed, what ``eval.protocol`` passes to :func:`run`),
the rank and device under ``torchrun`` in :mod:`sgr.utils.distributed`; this module is the loop.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from sgr.checkpoint import CKPT_DIR, CheckpointError, checkpoint_paths, newest_readable, save_checkpoint, set_rng_state
from sgr.config import RunConfig
from sgr.data.caches import cache_fingerprint, cached_sentences, ensure_caches
from sgr.data.dataset import SGRDataset, StepSampler, collate
from sgr.data.files import DatasetError
from sgr.nn.compiled import compile_encoder
from sgr.nn.encoders import EncoderUnavailable, build_encoder
from sgr.nn.precision import cpu_support, grad_scaler
from sgr.policies import WeightsUnavailable, build_policy, check_weights, get_method
from sgr.train_args import (  # noqa: F401  (TrainArgs and the parser are this command's API too)
    TrainArgs,
    UserError,
    build_parser,
    config_from_args,
    identity_difference,
    resume_config,
)
from sgr.utils import interrupt
from sgr.utils.distributed import Dist, barrier, init_distributed, resolve_device
from sgr.utils.memory import keep_freed_memory
from sgr.utils.paths import RunInUse, clear_dir, open_jsonl_for_append, run_lock


# =========================================================================== schedule, metrics, batches
def lr_lambda(warmup: int, total: int):
    """Linear warm-up to 1 over ``warmup`` steps, then cosine decay to 0 at ``total``."""

    def f(step: int) -> float:
        if warmup > 0 and step < warmup:
            return (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    return f


def _truncate_metrics(path: Path, step: int) -> float:
    """Drop records after ``step`` (logged by an interrupted run past its last checkpoint); returns
    the ``time_s`` of the last record kept (0.0 without one), where a resumed run's clock goes on."""
    if not path.exists():
        return 0.0
    keep, seconds = [], 0.0
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            if int(rec["step"]) <= step:
                keep.append(line)
                seconds = float(rec.get("time_s", seconds))
        except (ValueError, KeyError, TypeError):
            continue
    tmp = interrupt.scratch(path.with_name(f".{path.name}.tmp-{os.getpid()}"))
    tmp.write_text("".join(ln + "\n" for ln in keep))
    interrupt.commit(tmp, path)
    return seconds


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
    make_encoder = _encoder_factory(cfg, device)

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
    if cfg.model.language:  # what training reads of every instruction, for acting on them without a text encoder
        policy.remember_sentences(cached_sentences(caches))
    policy.to(device)
    if cfg.train.compile:
        compile_encoder(policy, "sgr.train")
    params = policy.trainable_parameters()
    opt = torch.optim.AdamW(params, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg.train.warmup, cfg.train.iters))
    start = 0
    if resume_state is not None:
        opt.load_state_dict(resume_state["optimizer"])
        sched.load_state_dict(resume_state["scheduler"])
        start = int(resume_state["step"])
        set_rng_state(resume_state["rng"])
    scaler = grad_scaler(device.type, cfg.train.precision)  # fp16's loss scaling; a pass-through otherwise
    if dd.main and cfg.train.precision != "fp32" and device.type == "cpu":
        print(f"precision: {cpu_support(cfg.train.precision)[1]}", file=sys.stderr)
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
    before = 0.0  # training seconds of the invocations before this one, up to the checkpoint resumed
    if dd.main and start > 0:
        before = _truncate_metrics(run / "metrics.jsonl", start)
    writer = SummaryWriter(str(run / "tb"), purge_step=start + 1 if start else None) if dd.main else None
    metrics = open_jsonl_for_append(run / "metrics.jsonl", "sgr.train") if dd.main else None
    bar = tqdm(
        total=total,
        initial=start,
        desc=f"{cfg.model.method}",
        disable=not (progress and dd.main),
        dynamic_ncols=True,
    )
    last_loss, last_ckpt, step = float("nan"), None, start
    policy.train()
    t0 = time.perf_counter() - before  # time_s: training seconds since step 0, over every invocation
    try:
        for step, batch in enumerate(loader, start=start + 1):
            batch = _to_device(batch, device)
            loss, logs = model(batch)
            if not math.isfinite(logs["loss"]):  # before the step: no NaN reaches the weights or a checkpoint
                kept = last_ckpt or next((path for _, path in reversed(checkpoint_paths(run))), None)
                raise UserError(
                    f"the loss is {logs['loss']} at step {step}: training stopped; the last good checkpoint is "
                    f"{kept or 'none (none was saved)'}; lower --lr or check the dataset"
                )
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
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
def run(a: TrainArgs) -> dict[str, Any]:
    """Train (or resume, or find finished) the run ``a`` describes; returns ``{'step', 'loss',
    'checkpoint'}`` (``loss`` None when the run had already reached ``iters``). The process is the
    one writer of ``--out`` while it runs (``sgr.utils.paths.run_lock``; a distributed run's rank 0).
    Bad input raises :class:`UserError`, :class:`DatasetError`, :class:`EncoderUnavailable`,
    :class:`WeightsUnavailable` or :class:`CheckpointError`, each with a one-line message."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    keep_freed_memory()  # each step reuses the last one's pages (sgr.utils.memory)
    if a.threads:
        torch.set_num_threads(a.threads)
    try:
        fresh = config_from_args(a)
    except ValueError as e:
        raise UserError(str(e)) from e
    out_dir = Path(a.out)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out {out_dir} is a file; pass a directory")
    with contextlib.ExitStack() as held:
        if int(os.environ.get("RANK", "0")) == 0:
            try:
                held.enter_context(run_lock(out_dir))
            except RunInUse as e:
                raise UserError(str(e)) from None
            except OSError as e:
                raise UserError(f"--out {out_dir}: {e.strerror or e}; pass another directory") from None
        if a.overwrite and out_dir.is_dir():
            clear_dir(out_dir)
        return _run(a, fresh, out_dir)


def build_caches(a: TrainArgs, progress: bool = True) -> None:
    """Build the dataset caches (points, image features, sentences) the run ``a`` describes will
    read, and nothing else: trainings started together afterwards then only read them. A missing
    dataset or encoder raises as :func:`run` does."""
    try:
        cfg = config_from_args(a)
    except ValueError as e:
        raise UserError(str(e)) from e
    check_weights(cfg)
    make_encoder = _encoder_factory(cfg, resolve_device(cfg.train.device, Dist()))
    ensure_caches(cfg.data.datasets, cfg, get_method(cfg.model.method), make_encoder, build=True, progress=progress)


def _encoder_factory(cfg: RunConfig, device):
    """What builds ``cfg``'s frozen 2D encoder on ``device``, called only where a cache is missing."""
    enc_cfg = cfg.model.encoder
    return lambda: build_encoder(enc_cfg.name, enc_cfg.image_size, enc_cfg.clip_weights).to(device)


def _run(a: TrainArgs, fresh: RunConfig, out_dir: Path) -> dict[str, Any]:
    """:func:`run` once ``--out`` is this process's."""
    dd = Dist()
    try:
        newest = newest_readable(out_dir) if checkpoint_paths(out_dir) else None
        if checkpoint_paths(out_dir) and newest is None:
            raise UserError(
                f"no readable checkpoint in {out_dir / CKPT_DIR}; pass a new --out (or delete the directory)"
            )
        resume_state = newest[2] if newest else None
        cfg = resume_config(resume_state["config"], a, fresh, out_dir) if resume_state else fresh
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


cli = interrupt.command(main, "sgr.train")

if __name__ == "__main__":
    cli()
