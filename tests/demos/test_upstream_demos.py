"""ManiSkill's own solutions record demos of its tasks; keyframes come from the heuristic."""

import json
import subprocess
import sys

import h5py
import pytest

from demos.generate import GenerateConfig, generate
from demos.keyframes import heuristic_keyframes, trajectory_arrays

pytestmark = pytest.mark.render


@pytest.mark.e2e
def test_pick_cube_demos_replay_and_carry_the_heuristics_keyframes(tmp_path):
    summary = generate(GenerateConfig("PickCubeSGR-v1", num=5), tmp_path, progress=False)
    out = tmp_path / "PickCubeSGR-v1"
    assert summary["succeeded"] == 5
    keyframes = json.loads((out / "keyframes.json").read_text())
    meta = json.loads((out / "trajectories.json").read_text())
    with h5py.File(out / "trajectories.h5") as f:
        for ep in meta["episodes"]:
            logged = keyframes[str(ep["episode_seed"])]
            # the keyframes the solution left are the heuristic's on the recorded trajectory
            steps = heuristic_keyframes(trajectory_arrays(f[f"traj_{ep['episode_id']}"]))
            assert [k["step"] for k in logged] == steps
            # reach above the cube (open), close on it, carry it to the goal (closed)
            assert len(logged) >= 3 and logged[0]["gripper_open"] == 1 and logged[-1]["gripper_open"] == 0
            assert all(k["ignore_collisions"] == 1 for k in logged)
    for extra in ([], ["--use-env-states"]):
        res = subprocess.run(
            [sys.executable, "-m", "demos.replay", "--traj-path", str(out / "trajectories.h5"), *extra],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert "5/5=100.00%" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]
