import json
import subprocess
import sys

import h5py
import pytest

from demos.generate import GenerateConfig, generate

pytestmark = pytest.mark.render


def test_generate_records_replayable_successes(tmp_path):
    summary = generate(GenerateConfig("ReachTarget-v1", num=3, seed_start=10), tmp_path, progress=False)
    out = tmp_path / "ReachTarget-v1"
    assert summary["succeeded"] == 3 and summary["attempted"] >= 3
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("env_id", "attempted", "succeeded", "failed_seeds", "seconds"):
        assert key in on_disk
    meta = json.loads((out / "trajectories.json").read_text())
    assert len(meta["episodes"]) == 3
    assert sorted(ep["episode_seed"] for ep in meta["episodes"]) == summary["seeds"]
    keyframes = json.loads((out / "keyframes.json").read_text())
    assert sorted(map(int, keyframes)) == summary["seeds"]
    with h5py.File(out / "trajectories.h5") as f:
        assert len(f.keys()) == 3 and "env_states" in f["traj_0"]
    assert not list(tmp_path.glob(".*tmp*")), "temporary directory left behind"
    # ManiSkill's own replay tool reproduces every success
    res = subprocess.run(
        [sys.executable, "-m", "demos.replay", "--traj-path", str(out / "trajectories.h5")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "3/3=100.00%" in res.stdout, res.stdout + res.stderr


def test_generate_two_workers(tmp_path):
    summary = generate(GenerateConfig("ReachShape-v1", num=4, workers=2), tmp_path, progress=False)
    assert summary["succeeded"] == 4
    meta = json.loads((tmp_path / "ReachShape-v1" / "trajectories.json").read_text())
    assert len({ep["episode_seed"] for ep in meta["episodes"]}) == 4


def test_generate_cli_bad_input(tmp_path):
    def run(*a):
        return subprocess.run(
            [sys.executable, "-m", "demos.generate", *a, "--out", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=120,
        )

    res = run("--task", "NoSuchTask")
    assert res.returncode == 2 and "unknown task" in res.stderr and "Traceback" not in res.stderr
    res = run("--task", "ReachShape", "--num", "0")
    assert res.returncode == 2 and "--num" in res.stderr
    res = run("--task", "OpenDoor", "--split", "unseen")
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0 and "no attribute splits" in res.stderr
    (tmp_path / "ReachShape-v1").mkdir()
    res = run("--task", "ReachShape", "--num", "1")
    assert res.returncode == 2 and "--overwrite" in res.stderr
    (tmp_path / "file").write_text("")
    res = subprocess.run(
        [sys.executable, "-m", "demos.generate", "--task", "ReachShape", "--out", str(tmp_path / "file")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and "is a file" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("env_id", __import__("maniskill_tasks").TASKS)
def test_every_task_replays_with_maniskill_tool(env_id, tmp_path):
    generate(GenerateConfig(env_id, num=2, max_attempts=6), tmp_path, progress=False)
    res = subprocess.run(
        [sys.executable, "-m", "demos.replay", "--traj-path", str(tmp_path / env_id / "trajectories.h5")],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert "2/2=100.00%" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]
