"""The prepared GPU check runs everywhere: on a machine without CUDA it prints the counts and says so."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.e2e
@pytest.mark.readme
def test_gpu_check_counts_and_skips_cuda_in_one_line_without_a_gpu(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: run scripts/gpu_check.sh itself")
    res = subprocess.run(
        ["bash", str(REPO / "scripts" / "gpu_check.sh")],
        capture_output=True,
        text=True,
        timeout=300,
        env={"PATH": "/usr/bin:/bin", "PY": sys.executable, "OUT": str(tmp_path / "run")},
    )
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.strip().splitlines()
    assert any(ln.startswith("gflop_step=") for ln in lines) and any(ln.startswith("total_mb=") for ln in lines)
    assert lines[-1].startswith("gpu_check: no CUDA device here")
    assert not (tmp_path / "run").exists()
