"""Mixed precision: which ``torch.autocast`` a run's ``--precision`` names, and what this machine does with it.

``fp32`` runs every op in float32 (the default). ``bf16`` and ``fp16`` run the networks' matrix
products and convolutions in that type under ``torch.autocast`` (LeRobot's ``use_amp``), while
the parameters, the optimizer state, the losses and every checkpoint stay float32; ``fp16``
scales the loss (``torch.amp.GradScaler``), since its gradients underflow without it. The
policies run only their encoders under autocast (:meth:`sgr.policies.base.KeyframePolicy.encode_amp`)
and pool, decode and score in float32; the fused grouped-MLP kernel picks the autocast type for
its two matrix products itself and keeps its BatchNorm statistics in float32 and float64.

On a CPU, bf16 matrix products are fast only where the CPU has bf16 units (``avx512_bf16`` or
``amx_bf16`` in ``/proc/cpuinfo``); elsewhere they are emulated and slower than fp32.
:func:`cpu_support` says which, and the trainer prints it in one line.
"""

from __future__ import annotations

import contextlib
from typing import Iterator

import torch

PRECISIONS = ("fp32", "bf16", "fp16")
"""the values of ``train.precision`` / ``--precision``"""

_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}

#: the CPU flags that run each reduced type's matrix products in hardware
CPU_UNITS = {"bf16": ("avx512_bf16", "amx_bf16"), "fp16": ("avx512_fp16", "amx_fp16")}


def autocast_dtype(precision: str) -> torch.dtype | None:
    """``torch.bfloat16`` / ``torch.float16`` for ``bf16`` / ``fp16``; None for ``fp32``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: choose from {PRECISIONS}")
    return _DTYPES.get(precision)


@contextlib.contextmanager
def autocast(device_type: str, precision: str) -> Iterator[None]:
    """``torch.autocast(device_type, dtype)`` for a reduced ``precision``; nothing for ``fp32`` (nor on
    devices without autocast, such as ``meta``, where :mod:`sgr.cost` counts a step)."""
    dtype = autocast_dtype(precision)
    if dtype is None or device_type not in ("cpu", "cuda"):
        yield
        return
    with torch.autocast(device_type, dtype=dtype):
        yield


def active_dtype(device_type: str) -> torch.dtype | None:
    """The type autocast gives matrix products on ``device_type`` here, or None where it is off."""
    if device_type not in ("cpu", "cuda") or not torch.is_autocast_enabled(device_type):
        return None
    return torch.get_autocast_dtype(device_type)


def cpu_flags() -> set[str]:
    """This CPU's feature flags (``/proc/cpuinfo``; empty where it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def cpu_support(precision: str) -> tuple[bool, str]:
    """(whether this CPU runs ``precision``'s matrix products in hardware, one line saying so)."""
    if precision == "fp32":
        return True, "fp32"
    units = [f for f in CPU_UNITS[precision] if f in cpu_flags()]
    if units:
        return True, f"{precision} on this CPU's {' and '.join(units)} units"
    return False, (
        f"{precision}: this CPU has none of {', '.join(CPU_UNITS[precision])}, so its {precision} matrix "
        "products are emulated (slower than fp32); the run goes on"
    )


def grad_scaler(device_type: str, precision: str) -> torch.amp.GradScaler:
    """A loss scaler that is on for ``fp16`` only (a pass-through otherwise)."""
    return torch.amp.GradScaler(device_type, enabled=precision == "fp16")


def matmul_gflops(
    precision: str = "fp32", size: int = 2048, device: str | torch.device = "cpu", seconds: float = 0.5
) -> float:
    """This machine's rate (GFLOP/s) on a ``size`` x ``size`` matrix product in ``precision``, on
    ``device`` with torch's current threads: the roofline a step's achieved rate is a fraction of."""
    import time

    dev = torch.device(device)
    dtype = autocast_dtype(precision) or torch.float32
    g = torch.Generator(device="cpu").manual_seed(0)
    a = torch.randn(size, size, generator=g).to(dev, dtype)
    b = torch.randn(size, size, generator=g).to(dev, dtype)

    def sync() -> None:
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    a @ b  # warm-up
    sync()
    reps, t0 = 0, time.perf_counter()
    while True:
        a @ b
        reps += 1
        sync()
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds and reps >= 2:
            return 2 * size**3 * reps / elapsed / 1e9
