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

    python -m sgr.bench --count --method peract --batch 8 --voxels 100 [--check] [--target cuda]
    python -m sgr.bench --table

``--count`` does not run the step: it counts it on the meta device (:mod:`sgr.cost`) in
seconds at any size and prints ``gflop_step=``, ``params_mb=``, ``grad_mb=``,
``activation_mb=``, ``optimizer_mb=`` and ``total_mb=``. ``--check`` also runs it for
real in a fresh process and prints ``measured_mb=``, the ratio, ``step_s=`` and
``achieved_gflops=``. ``--table`` does both for every method at two small sizes, then
counts the paper's sizes at batch 8 and 32 (docs/results.md, "Paper-size cost").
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
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import torch

from sgr import cost
from sgr.config import RunConfig, preset
from sgr.data.synthetic import synthetic_batch, with_synthetic_cameras
from sgr.nn.encoders import encoder_names
from sgr.nn.precision import PRECISIONS
from sgr.policies import WeightsUnavailable, build_policy, check_weights, get_method, method_names
from sgr.utils.interrupt import command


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
    opt = cost.step_optimizer(policy, cfg)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = cost.timed_steps(policy, opt, batch, device, warmup + iters)[warmup:]
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2**20
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return {
        "step_s": statistics.median(times),
        "peak_mem_mb": peak,
        "plan_s": plan_s,
        "params": sum(p.numel() for p in policy.trainable_parameters()),
    }


def roofline(cfg: RunConfig, batch_size: int, device: torch.device, step_s: float) -> dict[str, float]:
    """The step against what this machine does: its counted GFLOP (:func:`sgr.cost.count_step`), the
    rate it achieved, this machine's matrix-product rate in fp32 and in the step's precision (measured
    here, now, with the same threads) and the achieved rate as a fraction of the latter."""
    from sgr.nn.precision import matmul_gflops

    counted = RunConfig.from_dict({**cfg.to_dict(), "train": {**cfg.to_dict()["train"], "precision": "fp32"}})
    gflop = cost.count_step(counted, batch_size, target=device.type).gflop_step
    out = {
        "gflop_step": gflop,
        "achieved_gflops": gflop / step_s,
        "matmul_gflops_fp32": matmul_gflops("fp32", device=device),
    }
    prec = cfg.train.precision
    peak = out["matmul_gflops_fp32"]
    if prec != "fp32":
        peak = out[f"matmul_gflops_{prec}"] = matmul_gflops(prec, device=device)
    out["roofline_fraction"] = out["achieved_gflops"] / peak
    return out


def feature_cache_main(a: argparse.Namespace, device: torch.device) -> int:
    """``--feature-cache DS``: build DS's feature cache (the trainer's, for ``--method``) in fp32 and in
    ``--precision`` into a temporary directory, one after the other in this process; prints the
    seconds of each and their ratio (the cache is what a run spends before its first step)."""
    from sgr.data.caches import build_feature_cache
    from sgr.nn.encoders import build_encoder
    from sgr.train_args import TrainArgs, UserError, config_from_args

    try:
        cfg = config_from_args(
            TrainArgs(dataset=(a.feature_cache,), out="unused", method=a.method, preset=a.preset, encoder=a.encoder)
        )
    except (UserError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    e = cfg.model.encoder
    encoder = build_encoder(e.name, e.image_size, e.clip_weights).to(device).eval()
    print(machine_line(device))
    from sgr.data.files import dataset_info

    print(f"dataset={a.feature_cache} samples={dataset_info(a.feature_cache).num_samples} encoder={e.name}")
    seconds = {}
    with tempfile.TemporaryDirectory(prefix="sgr-bench-cache-") as tmp:
        for prec in dict.fromkeys(("fp32", a.precision)):
            cfg.train.precision = prec
            t = time.perf_counter()
            build_feature_cache(Path(a.feature_cache), cfg, Path(tmp) / f"features-{prec}.h5", encoder)
            seconds[prec] = time.perf_counter() - t
            print(f"feature_cache_s_{prec}={seconds[prec]:.3f}", flush=True)
    if a.precision != "fp32":
        print(f"speedup={seconds['fp32'] / seconds[a.precision]:.2f}")
    return 0


def count_main(cfg: RunConfig, a: argparse.Namespace, device: torch.device) -> int:
    """``--count [--check]``: the counted figures, one ``key=value`` per line."""
    with tempfile.TemporaryDirectory(prefix="sgr-count-") as tmp:
        if get_method(cfg.model.method).weights and not cfg.model.pretrained_weights:
            if cfg.model.method != "r3m":
                check_weights(cfg)  # raises: nothing to build the method from
            cfg.model.pretrained_weights = cost.r3m_layout_weights(tmp)
            print("note: r3m counted with random weights in R3M's layout (weights do not change the counts)")
        target = a.target or device.type
        t = time.perf_counter()
        c = cost.count_step(cfg, a.batch, target=target)
        count_s = time.perf_counter() - t
        sizes = f"voxels={a.voxels}" if hasattr(cfg.model.policy, "voxel_size") else f"points={a.points}"
        print(
            f"method={cfg.model.method} preset={a.preset} batch={a.batch} {sizes} encoder={cfg.model.encoder.name} "
            f"target={target}"
        )
        for key, value in asdict(c).items():
            print(f"{key}={value:.3f}" if key.startswith("gflop") else f"{key}={value:.1f}")
        print(f"count_s={count_s:.2f}")
        if a.check:
            print(machine_line(device))
            real = cost.measure_in_subprocess(cfg, a.batch, str(device), iters=a.iters)
            print(f"measured_mb={real['peak_mb']:.1f}")
            print(f"counted_over_measured={c.total_mb / real['peak_mb']:.3f}")
            print(f"step_s={real['step_s']:.3f}")
            print(f"achieved_gflops={c.gflop_step / real['step_s']:.2f}")
    return 0


#: A100 (SXM) published dense fp32 rate, non-tensor-core: the GPU projection's divisor.
A100_FP32_GFLOPS = 19_500.0
#: ``--table``'s reality-check sizes (batch, points, voxels) and paper sizes (points, voxels).
CHECK_SIZES = ((2, 1024, 20), (4, 2048, 40))
PAPER_POINTS, PAPER_VOXELS = 4096, 100


def _sized(base: RunConfig, method: str, points: int, voxels: int, weights: str | None) -> RunConfig:
    cfg = RunConfig.from_dict(base.to_dict())
    cfg.model.set_method(method, cfg.train.preset)
    cfg.data.num_points = points
    if hasattr(cfg.model.policy, "voxel_size"):
        cfg.model.policy.voxel_size = voxels
    cfg.model.pretrained_weights = weights if get_method(method).weights else None
    return RunConfig.from_dict(cfg.to_dict())


def table_main(base: RunConfig, a: argparse.Namespace, device: torch.device) -> int:
    """``--table``: every buildable method checked at two small sizes, then counted at the paper's sizes
    (batch 8 and 32), with projected step times; markdown on stdout, progress on stderr."""
    methods = [m for m in method_names() if not (get_method(m).weights and m != "r3m")]
    skipped = sorted(set(method_names()) - set(methods))
    print(machine_line(device))
    rates: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="sgr-count-") as tmp:
        weights = cost.r3m_layout_weights(tmp)
        print("\n| method | batch | size | counted MB | measured MB | counted / measured | step_s | GFLOP/s |")
        print("|---|---|---|---|---|---|---|---|")
        for m in methods:
            for b, n, v in CHECK_SIZES:
                b = min(b, 2) if m == "peract" else b
                cfg = _sized(base, m, n, v, weights)
                c = cost.count_step(cfg, b, target=device.type)
                real = cost.measure_in_subprocess(cfg, b, str(device), iters=a.iters)
                rates[m] = c.gflop_step / real["step_s"]
                size = f"{v}^3 voxels" if m == "peract" else f"{n} points"
                print(
                    f"| `{m}` | {b} | {size} | {c.total_mb:.0f} | {real['peak_mb']:.0f} | "
                    f"{c.total_mb / real['peak_mb']:.2f} | {real['step_s']:.2f} | {rates[m]:.1f} |",
                    flush=True,
                )
        print(
            "\n| method | batch | GFLOP / step | GB | FLOP / SGR's | memory / SGR's | "
            "projected s / step, this CPU | projected s / step, A100 fp32 peak |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for b in (8, 32):
            counts = {
                m: cost.count_step(_sized(base, m, PAPER_POINTS, PAPER_VOXELS, weights), b, target="cuda")
                for m in methods
            }
            ref = counts["sgr"]
            for m, c in counts.items():
                print(
                    f"| `{m}` | {b} | {c.gflop_step:,.0f} | {c.total_mb / 1024:.1f} | "
                    f"{c.gflop_step / ref.gflop_step:.1f}x | {c.total_mb / ref.total_mb:.1f}x | "
                    f"{c.gflop_step / rates[m]:,.0f} | {c.gflop_step / A100_FP32_GFLOPS:.3f} |",
                    flush=True,
                )
    if skipped:
        print(f"\nnot counted: {', '.join(skipped)} (cannot be built without its weights)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sgr.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="sgr", help=f"one of {', '.join(method_names())}")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--iters", type=int, default=3, help="timed steps (median reported)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed steps first")
    ap.add_argument("--encoder", default="effnet-lite0", help=f"dense-map shapes of: {', '.join(encoder_names())}")
    ap.add_argument("--language", action="store_true", help="with instruction grounding")
    ap.add_argument(
        "--grounding",
        action="store_true",
        help="sgrv2: with the grounding attention (needs --language; sgr.train's default for relational tasks)",
    )
    ap.add_argument("--device", default="auto")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    ap.add_argument("--voxels", type=int, default=100, help="peract: voxels per side (PerAct: 100)")
    ap.add_argument("--weights", help="local pretrained checkpoint for r3m / pointnext-ulip")
    ap.add_argument("--naive", metavar="PATH", help="also time the naive reference script at the same sizes")
    ap.add_argument(
        "--feature-cache",
        metavar="DS",
        help="instead of a step: time building dataset DS's feature cache in fp32 and in --precision",
    )
    ap.add_argument(
        "--no-roofline",
        action="store_true",
        help="skip the roofline lines (the counted GFLOP, the achieved rate, this machine's 2048 x 2048 "
        "matrix-product rate in fp32 and in --precision, and the fraction; about 2 s)",
    )
    ap.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="fp32",
        help="the step's autocast (train.precision): bf16 and fp16 run the encoders' products in that type",
    )
    ap.add_argument(
        "--preset",
        default="paper",
        choices=("smoke", "cpu", "paper"),
        help="model sizes (sgrv2: PointNeXt-XL at paper, PointNeXt-S at cpu; peract's grid is --voxels)",
    )
    ap.add_argument(
        "--count",
        action="store_true",
        help="count the step's FLOPs and memory on the meta device instead of running it (seconds at any size)",
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="with --count: also run the step for real in a fresh process and print the measured peak, "
        "the ratio and the achieved GFLOP/s",
    )
    ap.add_argument(
        "--table",
        action="store_true",
        help="every method: the --check at two small sizes, then counted at the paper's sizes, batch 8 "
        "and 32, with projected step times (markdown; minutes)",
    )
    ap.add_argument(
        "--target",
        choices=("cpu", "cuda"),
        help="with --count: make device-dependent choices as on this device (default: --device's)",
    )
    a = ap.parse_args(argv)
    for name in ("batch", "points", "iters", "voxels"):
        if getattr(a, name) < 1:
            print(f"error: --{name} must be at least 1, got {getattr(a, name)}", file=sys.stderr)
            return 2
    for name in ("threads", "warmup"):
        if getattr(a, name) < 0:
            print(f"error: --{name} must be at least 0, got {getattr(a, name)}", file=sys.stderr)
            return 2
    if a.naive and not os.path.isfile(a.naive):
        print(
            f"error: --naive {a.naive}: no such file (the reference is shared/bench/naive_pointnet_step.py)",
            file=sys.stderr,
        )
        return 2
    if a.device not in ("auto", "cpu") and not a.count and not a.table:
        if not a.device.startswith("cuda") or not torch.cuda.is_available():
            print(
                f"error: --device {a.device}: {'no CUDA device here' if a.device.startswith('cuda') else 'unknown'}; "
                "pass --device cpu (or auto), or count the step on another device with --count --target cuda",
                file=sys.stderr,
            )
            return 2
    if a.grounding and not (a.language and a.method == "sgrv2"):
        print(
            "error: --grounding is sgrv2's attention over the instruction; pass --method sgrv2 --language",
            file=sys.stderr,
        )
        return 2
    if a.check and not a.count:
        print("error: --check compares a count with a real step; pass --count with it", file=sys.stderr)
        return 2
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.feature_cache:
        return feature_cache_main(
            a, torch.device("cuda" if a.device == "auto" and torch.cuda.is_available() else "cpu")
        )
    dev_name = (
        "cuda" if (a.device == "auto" and torch.cuda.is_available()) else ("cpu" if a.device == "auto" else a.device)
    )
    device = torch.device(dev_name)
    try:
        cfg = preset(a.preset, a.method)
        cfg.model.encoder.name = a.encoder
        cfg.model.language = a.language
        own = cfg.model.policy  # the method's own settings, where it has these
        if hasattr(own, "grounding"):
            own.grounding = a.grounding
        cfg.data.num_points = a.points
        if hasattr(own, "voxel_size"):
            own.voxel_size = a.voxels
        cfg.model.pretrained_weights = a.weights
        cfg.train.batch_size = a.batch
        cfg.train.precision = a.precision
        cfg = with_synthetic_cameras(RunConfig.from_dict(cfg.to_dict()))
        if a.table:
            return table_main(cfg, a, device)
        if a.count:
            return count_main(cfg, a, device)
        check_weights(cfg)
    except (ValueError, WeightsUnavailable) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(machine_line(device))
    from sgr.utils.memory import keep_freed_memory

    keep_freed_memory()  # as sgr.train runs its steps
    res = bench(cfg, a.batch, a.iters, a.warmup, device)
    sizes = f"voxels={a.voxels}" if hasattr(cfg.model.policy, "voxel_size") else f"points={a.points}"
    print(
        f"method={a.method} preset={a.preset} batch={a.batch} {sizes} encoder={a.encoder} precision={a.precision} "
        f"params={res['params']} plan_s={res['plan_s']:.3f}"
    )
    if not a.no_roofline:
        for key, value in roofline(cfg, a.batch, device, res["step_s"]).items():
            # three decimals below 10 (a CPU without bf16 units emulates it at a fraction of a GFLOP/s)
            small = key in ("roofline_fraction", "gflop_step") or abs(value) < 10
            print(f"{key}={value:.3f}" if small else f"{key}={value:.1f}")
    if a.naive:
        naive = run_naive(a.naive, a.batch, a.points, a.iters, a.threads)
        print(f"naive_step_s={naive:.3f}")
        print(f"speedup={naive / res['step_s']:.2f}")
    print(f"step_s={res['step_s']:.3f}")
    print(f"peak_mem_mb={res['peak_mem_mb']:.0f}")
    return 0


cli = command(main, "sgr.bench")

if __name__ == "__main__":
    cli()
