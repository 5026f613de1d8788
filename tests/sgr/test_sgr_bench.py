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
