"""Counting a training step on the meta device (``sgr.cost``, ``sgr.bench --count``), checked against real steps."""

from __future__ import annotations

import warnings

import pytest
import torch
import torch.fx.experimental._config as fx_config
import torch.nn.functional as F

from sgr.config import RunConfig, preset
from sgr.cost import MB, _CountingMode, count_step, measure_in_subprocess, r3m_layout_weights
from sgr.data.synthetic import with_synthetic_cameras
from sgr.nn import pointnext
from sgr.policies import get_method, method_names

#: Every method that can be built here (pointnext-ulip has no loadable weights by design).
BUILDABLE = [m for m in method_names() if m != "pointnext-ulip"]


def _cfg(method: str, tmp_path, points: int = 1024, voxels: int = 20) -> RunConfig:
    cfg = with_synthetic_cameras(preset("cpu"))
    cfg.model.set_method(method, cfg.train.preset)
    cfg.data.num_points = points
    cfg.model.policy.voxel_size = voxels
    if get_method(method).weights:
        cfg.model.pretrained_weights = r3m_layout_weights(str(tmp_path))
    return RunConfig.from_dict(cfg.to_dict())


@pytest.mark.parametrize("method", BUILDABLE)
def test_meta_step_counts_as_the_real_step(method, tmp_path):
    """The same FLOPs and (to data-dependent masks) the same memory on meta as on real CPU tensors."""
    cfg = _cfg(method, tmp_path)
    meta, real = count_step(cfg, 2), count_step(cfg, 2, real=True)
    assert meta.gflop_step == real.gflop_step > meta.gflop_forward > 0
    assert meta.params_mb == real.params_mb and meta.optimizer_mb == real.optimizer_mb
    assert meta.total_mb == pytest.approx(real.total_mb, rel=0.01)
    assert meta.activation_mb == pytest.approx(real.activation_mb, rel=0.01)
    # AdamW: two moments per trainable parameter; gradients as large as the trainable parameters
    assert meta.optimizer_mb == pytest.approx(2 * meta.grad_mb, rel=1e-6)
    assert meta.total_mb >= meta.params_mb + meta.grad_mb + meta.optimizer_mb


@pytest.mark.e2e
@pytest.mark.parametrize("method", BUILDABLE)
def test_counted_memory_is_within_25_percent_of_a_real_step(method, tmp_path):
    """The counted peak against the resident-set increase of a real first step in a fresh process."""
    cfg = _cfg(method, tmp_path)
    counted = count_step(cfg, 4).total_mb
    measured = measure_in_subprocess(cfg, 4, "cpu", iters=1)
    assert measured["step_s"] > 0
    assert abs(counted - measured["peak_mb"]) <= 0.25 * measured["peak_mb"], (counted, measured)


def test_counting_mode_on_known_ops():
    """Dense and sparse products, and the live-bytes peak of a known sequence of allocations."""
    a = torch.empty(64, 32, device="meta")
    b = torch.empty(32, 16, device="meta")
    with _CountingMode() as mode:
        c = a @ b
    assert mode.flops == 2 * 64 * 32 * 16 and tuple(c.shape) == (64, 16)

    idx = torch.tensor([[0, 2], [1, 1], [3, 0]])  # 3 rows, 2 entries each, over 4 columns
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sp = torch.sparse_csr_tensor(torch.arange(0, 7, 2), idx.reshape(-1), torch.ones(6), size=(3, 4))
    dense = torch.rand(4, 5)
    with _CountingMode() as mode:
        out = sp @ dense
    assert mode.flops == 2 * 6 * 5
    torch.testing.assert_close(out, sp.to_dense() @ dense)

    with _CountingMode() as mode:
        x = torch.empty(MB // 4, device="meta")  # 1 MiB
        y = torch.empty(MB // 2, device="meta")  # 2 MiB
        del x
        z = torch.empty(MB // 4, device="meta")
        del y, z
    assert mode.peak_bytes == 3 * MB


def test_count_leaves_no_patch_behind(tmp_path):
    sdpa, chunks, flag = (
        F.scaled_dot_product_attention,
        pointnext.chunk_elems,
        fx_config.meta_nonzero_assume_all_nonzero,
    )
    count_step(_cfg("peract", tmp_path), 1)
    count_step(_cfg("sgr", tmp_path), 1, target="cuda")
    assert F.scaled_dot_product_attention is sdpa and pointnext.chunk_elems is chunks
    assert fx_config.meta_nonzero_assume_all_nonzero == flag
    with pytest.raises(ValueError, match="target"):
        count_step(_cfg("sgr", tmp_path), 1, target="tpu")


def _figures(out: str) -> dict[str, float]:
    return {k: float(v) for k, v in (ln.split("=", 1) for ln in out.splitlines() if "=" in ln and " " not in ln)}


def test_bench_count_at_paper_sizes(capsys):
    """The issue's two commands: each counts in seconds and prints every figure."""
    from sgr.bench import main

    keys = ("gflop_step", "params_mb", "activation_mb", "optimizer_mb", "total_mb")
    assert main(["--count", "--method", "peract", "--batch", "8", "--voxels", "100"]) == 0
    peract = _figures(capsys.readouterr().out)
    assert main(["--count", "--method", "sgr", "--batch", "8", "--points", "4096"]) == 0
    sgr = _figures(capsys.readouterr().out)
    for fig in (peract, sgr):
        assert all(fig[k] > 0 for k in keys) and fig["count_s"] < 60
    assert peract["total_mb"] > 10 * sgr["total_mb"] and peract["gflop_step"] > 10 * sgr["gflop_step"]


@pytest.mark.e2e  # --check measures a step in a process of its own
def test_bench_count_check_and_errors(capsys):
    from sgr.bench import main

    assert (
        main(
            [
                "--count",
                "--check",
                "--method",
                "pointnext-lfs",
                "--preset",
                "cpu",
                "--batch",
                "2",
                "--points",
                "512",
                "--iters",
                "1",
            ]
        )
        == 0
    )
    fig = _figures(capsys.readouterr().out)
    assert fig["measured_mb"] > 0 and fig["achieved_gflops"] == pytest.approx(
        fig["gflop_step"] / fig["step_s"], rel=0.05
    )
    for argv, needle in (
        (["--count", "--method", "pointnext-ulip"], "pointnext-ulip"),
        (["--check", "--method", "sgr"], "--count"),
        (["--count", "--method", "sgr", "--batch", "0"], "--batch"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and needle in err[0]
