"""Count a training step's FLOPs and memory without running it: ``python -m sgr.bench --count``.

The step (forward, backward, AdamW update) runs on the ``meta`` device, where every
tensor has a shape and no data, under one :class:`~torch.utils._python_dispatch.TorchDispatchMode`
that

* counts FLOPs with torch's own formulas (:data:`torch.utils.flop_counter.flop_registry`:
  matrix products, convolutions, attention; elementwise ops, gathers and reductions are
  not counted, as in every FLOP counter) plus ``2 * nnz * columns`` for the sparse
  products of the fused grouped-MLP kernel (:mod:`sgr.nn.grouped_mlp`);
* tracks every storage an op creates and when it dies (a weak reference to the storage),
  so the peak of live bytes is what an allocator without fragmentation would need;
* answers the few data-dependent ops a step has (``Tensor.item`` in the logs,
  ``bincount`` with a ``minlength``, boolean masks, which meta treats as all-true) with
  shape-only results: the counted step takes the same code path as a real one, only the
  logged numbers are meaningless.

A paper-size step of any method counts in seconds. :func:`measure_step` runs the same step
for real (CPU: the process's peak resident set increase via ``/proc/self/clear_refs``;
CUDA: peak allocated), which is how the counts are checked (``tests/sgr/test_sgr_cost.py``).
"""

from __future__ import annotations

import contextlib
import gc
import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import torch
import torch.fx.experimental._config as fx_config
import torch.nn.functional as F
from torch.multiprocessing.reductions import StorageWeakRef
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten
from torch.utils.flop_counter import flop_registry, sdpa_backward_flop_count, sdpa_flop_count

from sgr.config import RunConfig

MB = 2**20
_aten = torch.ops.aten


@dataclass
class StepCost:
    """Counted cost of one optimizer step (FLOPs; bytes as MiB).

    Attributes:
        gflop_step: forward + backward FLOPs / 1e9 (the optimizer's elementwise update is not counted).
        gflop_forward: the forward part.
        params_mb: parameters and buffers (trainable and frozen).
        grad_mb: gradients of the trainable parameters.
        activation_mb: tensors alive at the end of the forward pass (saved for backward) - their peak.
        optimizer_mb: AdamW's moment estimates.
        total_mb: peak live bytes over the whole step, parameters included.
    """

    gflop_step: float
    gflop_forward: float
    params_mb: float
    grad_mb: float
    activation_mb: float
    optimizer_mb: float
    total_mb: float


def _storage(t: torch.Tensor) -> tuple[int, int, StorageWeakRef] | None:
    if t.layout != torch.strided:
        return None  # sparse tensors: their index/value tensors are tracked as they are made
    s = t.untyped_storage()
    return s._cdata, s.nbytes(), StorageWeakRef(s)


class _CountingMode(TorchDispatchMode):
    """FLOPs, live storage bytes and meta answers for data-dependent ops (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__()
        self.flops = 0
        self.live: dict[int, tuple[int, StorageWeakRef]] = {}
        self.live_bytes = 0
        self.peak_bytes = 0

    def track(self, tensors: list[Any]) -> None:
        for t in tensors:
            if isinstance(t, torch.Tensor):
                st = _storage(t)
                if st is not None and st[0] not in self.live:
                    self.live[st[0]] = (st[1], st[2])
                    self.live_bytes += st[1]

    def sweep(self) -> int:
        """Drop dead storages; returns the live bytes."""
        dead = [k for k, (_, ref) in self.live.items() if ref.expired()]
        for k in dead:
            self.live_bytes -= self.live.pop(k)[0]
        return self.live_bytes

    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        kwargs = kwargs or {}
        packet = func._overloadpacket
        flat, _ = tree_flatten((args, kwargs))
        meta = any(isinstance(t, torch.Tensor) and t.device.type == "meta" for t in flat)
        if meta and func is _aten._local_scalar_dense.default:
            t = args[0]
            return False if t.dtype == torch.bool else (0.0 if t.dtype.is_floating_point else 0)
        if meta and packet is _aten.bincount:
            minlength = kwargs.get("minlength", args[2] if len(args) > 2 else 0)
            out = torch.zeros(int(minlength), dtype=torch.long, device="meta")
        elif packet in (_aten.mm, _aten.addmm) and any(
            isinstance(t, torch.Tensor) and t.layout != torch.strided for t in flat
        ):
            a, b = (args[0], args[1]) if packet is _aten.mm else (args[1], args[2])
            sparse = a if a.layout != torch.strided else b
            dense = b if sparse is a else a
            nnz = sparse.col_indices().numel() if sparse.layout == torch.sparse_csr else sparse._nnz()
            self.flops += 2 * nnz * (dense.shape[1] if sparse is a else dense.shape[0])
            if meta:
                out = torch.empty(a.shape[0], b.shape[1], dtype=dense.dtype, device="meta")
            else:
                out = func(*args, **kwargs)
        else:
            out = func(*args, **kwargs)
            if packet in flop_registry:
                self.flops += flop_registry[packet](*args, **kwargs, out_val=out)
            elif packet is _aten._scaled_dot_product_flash_attention_for_cpu:
                self.flops += sdpa_flop_count(args[0].shape, args[1].shape, args[2].shape)
            elif packet is _aten._scaled_dot_product_flash_attention_for_cpu_backward:
                self.flops += sdpa_backward_flop_count(args[0].shape, args[1].shape, args[2].shape, args[3].shape)
        outs, _ = tree_flatten(out)
        self.track(outs)
        self.peak_bytes = max(self.peak_bytes, self.sweep() + self.workspace(packet, args, outs))
        return out

    @staticmethod
    def workspace(packet: Any, args: tuple, outs: list[Any]) -> int:
        """Bytes a kernel holds beyond its inputs and outputs while it runs (only convolutions are modelled).

        oneDNN's CPU convolutions reorder their operands to blocked layouts: measured on this
        project's CPU, a forward holds about ``max(input, output)`` more and a backward about
        ``grad_output + input (+ grad_input)`` (``python -m sgr.bench --count --check``
        compares the totals with real steps).
        """
        if packet is _aten.convolution:
            return max(_nbytes([args[0]]), _nbytes([o for o in outs if isinstance(o, torch.Tensor)][:1]))
        if packet is _aten.convolution_backward:
            grad_in = outs[0] if outs and isinstance(outs[0], torch.Tensor) else None
            return _nbytes([args[0]]) + _nbytes([args[1]]) + (_nbytes([grad_in]) if grad_in is not None else 0)
        return 0


@contextlib.contextmanager
def _fused_attention_on_meta() -> Iterator[None]:
    """On meta, ``scaled_dot_product_attention`` takes the math path and materialises the (L x L)
    scores; CPU and CUDA run a fused kernel that does not. Count the fused kernel (flash attention,
    CPU flavour: same shapes and saved tensors as CUDA's)."""
    original = F.scaled_dot_product_attention

    def fused(query, key, value, attn_mask=None, dropout_p=0.0, is_causal=False, scale=None, **kw):
        if query.device.type != "meta" or attn_mask is not None or kw.get("enable_gqa"):
            return original(
                query,
                key,
                value,
                attn_mask=attn_mask,
                dropout_p=dropout_p,
                is_causal=is_causal,
                scale=scale,
                **kw,
            )
        return _aten._scaled_dot_product_flash_attention_for_cpu(query, key, value, dropout_p, is_causal, scale=scale)[
            0
        ]

    F.scaled_dot_product_attention = fused
    try:
        yield
    finally:
        F.scaled_dot_product_attention = original


def _on_meta(batch: dict[str, Any]) -> dict[str, Any]:
    return {k: (v.to("meta") if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def _nbytes(tensors: Any) -> int:
    seen, total = set(), 0
    for t in tensors:
        st = _storage(t)
        if st is not None and st[0] not in seen:
            seen.add(st[0])
            total += st[1]
    return total


def step_optimizer(policy: torch.nn.Module, cfg: RunConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(policy.trainable_parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)


def timed_steps(
    policy: torch.nn.Module,
    opt: torch.optim.Optimizer,
    batch: dict[str, Any],
    device: torch.device,
    steps: int,
    after: Callable[[int], None] | None = None,
) -> list[float]:
    """Run ``steps`` training steps (forward, backward, optimizer step) on one batch; the seconds of
    each (CUDA synchronised before and after). ``after(i)`` runs after step ``i``, outside its time
    (:func:`measure_step` reads the memory high-water mark there). Shared by ``sgr.bench`` and
    :func:`measure_step`."""
    times = []
    for i in range(steps):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        loss, _ = policy(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        del loss
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - t)
        if after is not None:
            after(i)
    return times


@contextlib.contextmanager
def _as_device(target: str) -> Iterator[None]:
    """Device-dependent choices (the fused kernel's chunk size) made as on ``target`` ('cpu' or 'cuda')."""
    from sgr.nn import pointnext

    original = pointnext.chunk_elems
    pointnext.chunk_elems = lambda device: original(torch.device(target if device.type == "meta" else device.type))
    try:
        yield
    finally:
        pointnext.chunk_elems = original


def count_step(cfg: RunConfig, batch_size: int, target: str = "cpu", *, real: bool = False) -> StepCost:
    """Count one training step of ``cfg.model.method`` at ``batch_size`` on the meta device (seconds),
    with the device-dependent choices of ``target`` ('cpu' or 'cuda').

    ``real=True`` counts the same step as it runs on the CPU (slow at large sizes): the test that the
    meta step is the real one."""
    from sgr.data.synthetic import synthetic_batch
    from sgr.policies import build_policy, get_method

    if target not in ("cpu", "cuda"):
        raise ValueError(f"target must be 'cpu' or 'cuda', not {target!r}")

    spec = get_method(cfg.model.method)
    batch = synthetic_batch(cfg, spec, batch_size, seed=cfg.train.seed)
    torch.manual_seed(cfg.train.seed)
    policy = build_policy(cfg).train()
    if not real:
        batch, policy = _on_meta(batch), policy.to("meta")
    opt = step_optimizer(policy, cfg)
    tensors = [*policy.parameters(), *policy.buffers()]
    params = _nbytes(tensors)
    mode = _CountingMode()
    with contextlib.ExitStack() as stack:
        stack.callback(setattr, fx_config, "meta_nonzero_assume_all_nonzero", fx_config.meta_nonzero_assume_all_nonzero)
        fx_config.meta_nonzero_assume_all_nonzero = True  # boolean masks: every element selected
        if not real:
            stack.enter_context(_fused_attention_on_meta())
            stack.enter_context(_as_device(target))
        mode.track(tensors)
        mode.peak_bytes = mode.live_bytes
        with mode:
            loss, _ = policy(batch)
            forward_flops = mode.flops
            activation = mode.sweep() - params
            opt.zero_grad(set_to_none=True)
            loss.backward()
            del loss
            grads = _nbytes([p.grad for p in policy.trainable_parameters() if p.grad is not None])
            opt.step()
        state = _nbytes(
            [v for s in opt.state.values() for v in s.values() if isinstance(v, torch.Tensor) and v.dim() > 0]
        )
    return StepCost(
        gflop_step=mode.flops / 1e9,
        gflop_forward=forward_flops / 1e9,
        params_mb=params / MB,
        grad_mb=grads / MB,
        activation_mb=activation / MB,
        optimizer_mb=state / MB,
        total_mb=mode.peak_bytes / MB,
    )


def _rss_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def peak_tracker(device: torch.device) -> tuple[Callable[[], None], Callable[[], float]]:
    """``(start, peak_increase_mb)``: CUDA peak allocated, or on CPU the resident-set high-water mark
    (reset through ``/proc/self/clear_refs``, Linux 4.0+) above the resident set at ``start``."""
    if device.type == "cuda":
        base = [0]

        def start() -> None:
            torch.cuda.synchronize(device)
            torch.cuda.reset_peak_memory_stats(device)
            base[0] = torch.cuda.memory_allocated(device)

        def peak() -> float:
            torch.cuda.synchronize(device)
            return (torch.cuda.max_memory_allocated(device) - base[0]) / MB

        return start, peak
    base = [0]

    def start_cpu() -> None:
        gc.collect()
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        base[0] = _rss_kib("VmRSS")

    def peak_cpu() -> float:
        return (_rss_kib("VmHWM") - base[0]) / 1024

    return start_cpu, peak_cpu


def measure_step(cfg: RunConfig, batch_size: int, device: torch.device, *, iters: int = 1) -> dict[str, float]:
    """Run the step for real: the memory it adds (building the model included) and its median time.

    The first step is the one measured for memory (it allocates the gradients and AdamW's state,
    as :func:`count_step` counts them); ``iters`` more steps are timed. Returns ``peak_mb`` and
    ``step_s``. Run it in a fresh process for a clean high-water mark (``sgr.bench --count
    --check`` does).
    """
    from sgr.data.synthetic import synthetic_batch
    from sgr.policies import build_policy, get_method

    spec = get_method(cfg.model.method)
    batch = synthetic_batch(cfg, spec, batch_size, seed=cfg.train.seed)
    batch = {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    # first-use costs (thread pools, kernel caches, the modules the optimizer imports) outside the measurement
    warm = build_policy(cfg).to(device).train()
    warm_opt = step_optimizer(warm, cfg)
    loss, _ = warm(batch)
    loss.backward()
    warm_opt.step()
    del warm, warm_opt, loss
    start, peak = peak_tracker(device)
    start()
    torch.manual_seed(cfg.train.seed)
    policy = build_policy(cfg).to(device).train()
    opt = step_optimizer(policy, cfg)
    peaks: list[float] = []
    times = timed_steps(policy, opt, batch, device, 1 + iters, after=lambda i: peaks.append(peak()) if i == 0 else None)
    peak_mb = peaks[0]
    times = sorted(times[1:])
    return {"peak_mb": peak_mb, "step_s": times[len(times) // 2] if times else float("nan")}


MEASURE_ENV = {"MALLOC_MMAP_THRESHOLD_": "131072"}
"""glibc otherwise raises its mmap threshold as blocks are freed and keeps freed tensors resident,
which hides a fresh model's allocations from the resident set; a fixed threshold returns them."""


def measure_in_subprocess(cfg: RunConfig, batch_size: int, device: str, iters: int = 1) -> dict[str, float]:
    """:func:`measure_step` in a fresh interpreter (a clean high-water mark and allocator)."""
    import json
    import subprocess
    import sys

    env = {**os.environ, **MEASURE_ENV}
    cmd = [sys.executable, "-m", "sgr.cost", json.dumps(cfg.to_dict()), str(batch_size), device, str(iters)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode != 0 or not lines:
        raise RuntimeError(
            f"measuring a real step failed ({res.returncode}): {(res.stderr or res.stdout).strip()[-300:]}"
        )
    return json.loads(lines[-1])


def r3m_layout_weights(directory: str) -> str:
    """A random checkpoint in R3M's layout, so ``r3m`` can be built for counting (values do not change counts)."""
    import torchvision

    net = torchvision.models.resnet50(weights=None)
    sd = {f"module.convnet.{k}": v for k, v in net.state_dict().items() if not k.startswith("fc.")}
    path = os.path.join(directory, "r3m-layout-random.pt")
    torch.save({"r3m": sd}, path)
    return path


def _main(argv: list[str]) -> int:
    """``python -m sgr.cost CONFIG_JSON BATCH DEVICE ITERS``: one JSON line of :func:`measure_step`."""
    import json

    cfg = RunConfig.from_dict(json.loads(argv[0]))
    print(json.dumps(measure_step(cfg, int(argv[1]), torch.device(argv[2]), iters=int(argv[3]))))
    return 0


__all__ = [
    "MEASURE_ENV",
    "StepCost",
    "count_step",
    "measure_in_subprocess",
    "measure_step",
    "peak_tracker",
    "r3m_layout_weights",
]

if __name__ == "__main__":
    import sys

    from sgr.utils.interrupt import run_main

    sys.exit(run_main(_main, "sgr.cost", sys.argv[1:]))
