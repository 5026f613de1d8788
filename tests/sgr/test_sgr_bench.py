import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.e2e
def test_bench_prints_step_and_memory_last():
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "sgr.bench",
            "--method",
            "sgr",
            "--batch",
            "2",
            "--points",
            "256",
            "--iters",
            "2",
            "--threads",
            "1",
            "--encoder",
            "random",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert re.fullmatch(r"step_s=\d+\.\d+", lines[-2]) and float(lines[-2].split("=")[1]) > 0
    assert re.fullmatch(r"peak_mem_mb=\d+", lines[-1])
    assert lines[0].startswith("device=")


def test_bench_times_sgrv2_with_its_grounding_attention(capsys):
    from sgr.bench import main

    small = ["--batch", "2", "--points", "256", "--iters", "1", "--warmup", "0", "--encoder", "random"]
    assert main(["--method", "sgrv2", "--language", "--grounding", "--device", "cpu", *small]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-2].startswith("step_s=")
    # the attention reads the instruction, and only sgrv2 has one: one line naming the fix
    for bad in (["--method", "sgrv2", "--grounding"], ["--method", "sgr", "--language", "--grounding"]):
        assert main([*bad, *small]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--method sgrv2 --language" in err[0], err


def test_bench_prints_the_roofline_of_the_step_in_its_precision(capsys):
    """The counted GFLOP, the achieved rate and this machine's matrix-product rates, measured in the same
    invocation: the fraction is the achieved rate over the rate of the step's own precision."""
    from sgr.bench import main

    small = ["--method", "pointnext-lfs", "--batch", "2", "--points", "256", "--iters", "1", "--warmup", "0"]
    assert main([*small, "--encoder", "random", "--threads", "1", "--precision", "bf16"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    got = dict(ln.split("=", 1) for ln in lines if "=" in ln and " " not in ln)
    assert "precision=bf16" in lines[1]
    gflop, achieved, step = float(got["gflop_step"]), float(got["achieved_gflops"]), float(got["step_s"])
    assert gflop > 0 and abs(achieved - gflop / step) <= 0.05 * achieved + 0.1  # step_s is printed to 1 ms
    assert float(got["matmul_gflops_fp32"]) > 0 and float(got["matmul_gflops_bf16"]) > 0
    frac, expected = float(got["roofline_fraction"]), achieved / float(got["matmul_gflops_bf16"])
    assert abs(frac - expected) <= 0.01 + 0.01 * expected  # each figure printed to 3 decimals (a CPU without
    # bf16 units multiplies at 0.2 GFLOP/s, so the fraction can exceed 1 and its rounding grows with it)
    assert lines[-2].startswith("step_s=") and lines[-1].startswith("peak_mem_mb=")


@pytest.mark.parametrize(
    "bad, needle",
    [
        (["--threads", "-1"], "--threads must be at least 0"),
        (["--warmup", "-1"], "--warmup must be at least 0"),
        (["--naive", "missing.py"], "--naive missing.py: no such file"),
        (["--precision", "fp8"], "invalid choice"),
    ],
)
def test_bench_refuses_bad_arguments_before_any_step(bad, needle, capsys):
    from sgr.bench import main

    try:
        rc = main(["--batch", "2", "--points", "256", "--iters", "1", "--encoder", "random", *bad])
    except SystemExit as e:  # argparse's own refusals
        rc = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and needle in err[-1] and "Traceback" not in "\n".join(err), err


def test_bench_refuses_cuda_without_a_gpu(capsys):
    import torch

    from sgr.bench import main

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    assert main(["--device", "cuda", "--batch", "2", "--points", "256", "--encoder", "random"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no CUDA device here" in err[0]


def test_bench_times_the_feature_cache_in_fp32_and_the_reduced_precision(synth_ds, capsys):
    from sgr.bench import main

    assert main(["--feature-cache", str(synth_ds), "--encoder", "random", "--precision", "bf16", "--threads", "1"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    got = dict(ln.split("=", 1) for ln in out if "=" in ln and " " not in ln)
    assert float(got["feature_cache_s_fp32"]) > 0 and float(got["feature_cache_s_bf16"]) > 0
    fp32, bf16 = float(got["feature_cache_s_fp32"]), float(got["feature_cache_s_bf16"])
    assert abs(float(got["speedup"]) - fp32 / bf16) <= 0.05 * fp32 / bf16 + 0.01  # the seconds are printed to 1 ms
    assert not [p for p in synth_ds.iterdir() if p.name.startswith("features-") and "bf16" in p.name]
