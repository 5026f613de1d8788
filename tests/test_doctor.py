import subprocess
import sys

import pytest

pytestmark = pytest.mark.e2e  # each test runs the command in a fresh process (a renderer, env variables)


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
    assert clip.startswith("[FAIL]") and "does not exist" in clip and "fix:" in clip
    # CLIP is optional, but a checkpoint the user names must be there
    assert res.returncode == 1


def test_doctor_without_clip_weights_does_not_fail(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k != "SGR_CLIP_WEIGHTS"}
    res = _doctor("--skip-render", "--skip-plan", env=dict(env, HF_HUB_OFFLINE="1", HF_HOME=str(tmp_path)))
    clip = [ln for ln in res.stdout.splitlines() if "clip-rn50" in ln][0]
    assert res.returncode == 0 and not clip.startswith("[FAIL]"), res.stdout


def test_doctor_loads_clip_weights_as_training_does(tmp_path):
    """A garbage file fails where training fails, with the trainer's reason and fix, in one line."""
    from sgr.nn.encoders import EncoderUnavailable, build_encoder

    garbage = tmp_path / "RN50.pt"
    garbage.write_bytes(b"not a checkpoint" * 100)
    with pytest.raises(EncoderUnavailable) as e:
        build_encoder("clip-rn50", 256, str(garbage))  # what sgr.train --clip-weights does
    res = _doctor("--skip-render", "--skip-plan", "--clip-weights", str(garbage))
    assert "Traceback" not in res.stdout + res.stderr and res.stderr == "", res.stderr
    clip = [ln for ln in res.stdout.splitlines() if "] encoder clip-rn50" in ln]
    assert len(clip) == 1 and clip[0] == "[FAIL] encoder clip-rn50: " + str(e.value).removeprefix("clip-rn50: ")
    assert "cannot load" in clip[0] and "TorchScript" in clip[0] and "fix:" in clip[0]
    assert res.returncode == 1 and res.stdout.strip().splitlines()[-1] == "doctor: 1 problem(s): encoder clip-rn50"


@pytest.mark.slow
def test_doctor_accepts_a_valid_clip_state_dict(tmp_path):
    """open_clip's RN50 with random weights, saved as a state dict (float16: 200 MB), loads."""
    import open_clip
    import torch

    model = open_clip.create_model("RN50-quickgelu", pretrained=None)
    path = tmp_path / "rn50.pt"
    torch.save({k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}, path)
    del model
    res = _doctor("--skip-render", "--skip-plan", "--clip-weights", str(path))
    clip = [ln for ln in res.stdout.splitlines() if "clip-rn50" in ln][0]
    assert clip.startswith("[ok  ]") and "loads as training loads it" in clip and "(1024, 8, 8)" in clip, res.stdout
    assert res.returncode == 0 and "Traceback" not in res.stderr
