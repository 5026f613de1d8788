"""Time full optimizer steps of a method on synthetic data of the dataset's shapes: ``python -m sgr.bench``.

    python -m sgr.bench --method sgr --batch 8 --points 4096 --iters 3 [--naive PATH]
    python -m sgr.bench --method peract --batch 8 --voxels 100

The batch has the shapes a cached dataset yields (points, colours, pixels,
proprioception, the frozen encoder's dense maps, actions) and its FPS /
ball-query plan is computed once beforehand - as the point cache does - so a
step is forward, backward and the AdamW update. ``--naive PATH`` also runs the
naive reference script (``naive_pointnet_step.py``) in a subprocess at the same
sizes and thread count and prints the ratio. The last two lines are always
``step_s=<median seconds>`` and ``peak_mem_mb=<peak>`` (CUDA: peak allocated;
CPU: peak resident set of this process).
"""
from __future__ import annotations

import argparse
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import time
from typing import Sequence

import torch

from sgr.config import RunConfig, preset
from sgr.data import synthetic_batch
from sgr.encoders import encoder_names
from sgr.methods import WeightsUnavailable, build_policy, check_weights, get_method, method_names


def machine_line(device: torch.device) -> str:
    """One line naming the machine the numbers come from."""
    if device.type == "cuda":
        return f"device=cuda:{torch.cuda.get_device_name(device)} torch={torch.__version__}"
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        if names:
            cpu = names[0]
    except OSError:
        pass
    return f"device=cpu:{cpu} cores={os.cpu_count()} threads={torch.get_num_threads()} torch={torch.__version__}"


def run_naive(path: str, batch: int, points: int, iters: int, threads: int) -> float:
    """Run the naive reference script and return its ``naive_step_s``."""
    cmd = [sys.executable, path, "--batch", str(batch), "--points", str(points), "--iters", str(iters)]
    if threads:
        cmd += ["--threads", str(threads)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    m = re.search(r"naive_step_s=([0-9.]+)", res.stdout)
    if res.returncode != 0 or m is None:
        raise RuntimeError(f"naive reference failed ({res.returncode}): {(res.stderr or res.stdout).strip()[-300:]}")
    return float(m.group(1))


def bench(cfg: RunConfig, batch_size: int, iters: int, warmup: int, device: torch.device) -> dict[str, float]:
    """Median step time and peak memory of ``cfg.model.method`` at ``batch_size``."""
    spec = get_method(cfg.model.method)
    t = time.perf_counter()
    batch = synthetic_batch(cfg, spec, batch_size, seed=cfg.train.seed)
    plan_s = time.perf_counter() - t
    batch = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    torch.manual_seed(cfg.train.seed)
    policy = build_policy(cfg).to(device).train()
    opt = torch.optim.AdamW(policy.trainable_parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for i in range(warmup + iters):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        loss, _ = policy(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= warmup:
            times.append(time.perf_counter() - t)
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2 ** 20
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return {"step_s": statistics.median(times), "peak_mem_mb": peak, "plan_s": plan_s,
            "params": sum(p.numel() for p in policy.trainable_parameters())}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sgr.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="sgr", help=f"one of {', '.join(method_names())}")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--iters", type=int, default=3, help="timed steps (median reported)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed steps first")
    ap.add_argument("--encoder", default="effnet-lite0", help=f"dense-map shapes of: {', '.join(encoder_names())}")
    ap.add_argument("--language", action="store_true", help="with instruction grounding")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    ap.add_argument("--voxels", type=int, default=100, help="peract: voxels per side (PerAct: 100)")
    ap.add_argument("--weights", help="local pretrained checkpoint for r3m / pointnext-ulip")
    ap.add_argument("--naive", metavar="PATH", help="also time the naive reference script at the same sizes")
    ap.add_argument("--preset", default="paper", choices=("smoke", "cpu", "paper"),
                    help="model sizes (sgrv2: PointNeXt-XL at paper, PointNeXt-S at cpu; peract's grid is --voxels)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    dev_name = "cuda" if (a.device == "auto" and torch.cuda.is_available()) else ("cpu" if a.device == "auto" else a.device)
    device = torch.device(dev_name)
    try:
        cfg = preset(a.preset)
        cfg.model.method = a.method
        cfg.model.encoder.name = a.encoder
        cfg.model.language = a.language
        cfg.data.num_points = a.points
        cfg.model.peract.voxel_size = a.voxels
        cfg.model.pretrained_weights = a.weights
        cfg.train.batch_size = a.batch
        cfg = RunConfig.from_dict(cfg.to_dict())
        check_weights(cfg)
    except (ValueError, WeightsUnavailable) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(machine_line(device))
    res = bench(cfg, a.batch, a.iters, a.warmup, device)
    sizes = f"voxels={a.voxels}" if a.method == "peract" else f"points={a.points}"
    print(f"method={a.method} preset={a.preset} batch={a.batch} {sizes} encoder={a.encoder} params={res['params']} "
          f"plan_s={res['plan_s']:.3f}")
    if a.naive:
        naive = run_naive(a.naive, a.batch, a.points, a.iters, a.threads)
        print(f"naive_step_s={naive:.3f}")
        print(f"speedup={naive / res['step_s']:.2f}")
    print(f"step_s={res['step_s']:.3f}")
    print(f"peak_mem_mb={res['peak_mem_mb']:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
