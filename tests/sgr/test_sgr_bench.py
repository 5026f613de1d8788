import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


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
