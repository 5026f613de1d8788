import subprocess
import sys

import pytest


def _doctor(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "sgr.doctor", *args], capture_output=True, text=True, env=env, timeout=300
    )


@pytest.mark.render
def test_doctor_names_renderer_and_render_time():
    res = _doctor()
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    render = [line for line in res.stdout.splitlines() if "render:" in line][0]
    assert render.startswith("[ok  ]")
    assert "ms per camera" in render
    assert "[ok  ] plan:" in res.stdout
    assert "[ok  ] encoder effnet-lite0" in res.stdout
    assert res.stdout.strip().splitlines()[-1] == "doctor: ready"


def test_doctor_without_vulkan_driver_gives_fix_not_traceback(monkeypatch, tmp_path):
    import os

    env = dict(os.environ, VK_ICD_FILENAMES=str(tmp_path / "missing_icd.json"))
    res = _doctor("--skip-plan", env=env)
    assert res.returncode != 0
    out = res.stdout + res.stderr
    assert "Traceback" not in out
    line = [ln for ln in res.stdout.splitlines() if "render:" in ln][0]
    assert line.startswith("[FAIL]")
    assert "fix:" in line and "make setup" in line


def test_doctor_bad_clip_path_reported_with_fix(tmp_path):
    res = _doctor("--skip-render", "--skip-plan", "--clip-weights", str(tmp_path / "nope.pt"))
    assert "Traceback" not in res.stdout + res.stderr
    clip = [ln for ln in res.stdout.splitlines() if "clip-rn50" in ln][0]
    assert "does not exist" in clip and "fix:" in clip
    # CLIP is optional: a missing checkpoint alone does not fail the doctor
    assert res.returncode == 0
