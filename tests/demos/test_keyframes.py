import json

import gymnasium as gym
import h5py
import numpy as np
import pytest
from mani_skill.trajectory.utils import dict_to_list_of_dicts

from demos.build_dataset import _read_group
from demos.keyframes import (
    heuristic_keyframes,
    match_keyframes,
    next_keyframe,
    sample_steps,
    tcp_poses,
    trajectory_arrays,
)
from sgr.data import action

pytestmark = pytest.mark.render


@pytest.mark.parametrize("env_id", ["ReachShape-v1", "SlideBlockToColorTarget-v1"])
def test_heuristic_keyframes_fall_on_planner_targets(demo_root, env_id):
    d = demo_root / env_id
    meta = json.loads((d / "trajectories.json").read_text())
    log = json.loads((d / "keyframes.json").read_text())
    env = gym.make(env_id, obs_mode="none")
    with h5py.File(d / "trajectories.h5") as f:
        for ep in meta["episodes"]:
            traj = f[f"traj_{ep['episode_id']}"]
            arr = trajectory_arrays(traj)
            states = dict_to_list_of_dicts(_read_group(traj["env_states"]))
            env.reset(seed=ep["episode_seed"])
            found = heuristic_keyframes(arr)
            targets = log[str(ep["episode_seed"])]
            assert found[-1] == len(states) - 1
            matches = match_keyframes(tcp_poses(env, states, found), targets, 0.01, 5.0)
            assert None not in matches, (found, [t["step"] for t in targets], matches)
            # the heuristic misses no target: every logged target is hit by some keyframe
            assert set(matches) == set(range(len(targets)))
    env.close()


def test_heuristic_on_synthetic_trajectory():
    from demos.keyframes import TrajectoryArrays

    t = 40
    qvel = np.zeros((t + 1, 9))
    qvel[3:15, :7] = 0.5  # move, stop at 15..24, move again, stop until the end
    qvel[25:35, :7] = 0.5
    qpos = np.cumsum(qvel, 0) * 0.05
    g = np.ones(t + 1, bool)
    g[20:] = False  # gripper closes at state 20 while stopped
    keys = heuristic_keyframes(TrajectoryArrays(qpos, qvel, g))
    assert 16 in keys or 15 in keys  # the first stop
    assert 20 in keys  # gripper change
    assert keys[-1] == t
    assert not any(k < 15 for k in keys)  # no keyframe while at rest or accelerating


def test_every_keyframe_of_a_real_demo_round_trips(demo_root):
    log = json.loads((demo_root / "SlideBlockToColorTarget-v1" / "keyframes.json").read_text())
    targets = [k for eps in log.values() for k in eps]
    quat = np.array([k["quat"] for k in targets], np.float32)
    enc = action.encode_action(
        np.array([k["pos"] for k in targets], np.float32),
        quat,
        np.array([k["gripper_open"] for k in targets]),
        np.array([k["ignore_collisions"] for k in targets]),
    )
    dec = action.decode_action(
        enc["action/pos"], enc["action/rot_bins"], enc["action/open"], enc["action/ignore_collisions"]
    )
    err = np.degrees(np.asarray(action.quat_angle_between(dec.quat, quat)))
    assert err.max() <= 2.5 * np.sqrt(3) + 1e-3  # per-axis half-bin error of 2.5 degrees
    eul = np.degrees(np.asarray(action.quat_to_euler(quat)))
    eul_dec = np.degrees(np.asarray(action.quat_to_euler(dec.quat)))
    diff = (eul - eul_dec + 180) % 360 - 180
    assert np.abs(diff).max() <= 2.5 + 1e-3
    assert np.array_equal(dec.open, enc["action/open"])


def test_sample_steps_and_next_keyframe():
    steps = sample_steps([6, 30, 41], every_n=10)
    assert steps == [0, 6, 10, 20, 30, 40]
    assert sample_steps([6, 30, 41], every_n=0) == [0, 6, 30]  # decision states only: the arm at rest
    with pytest.raises(ValueError):
        sample_steps([6, 30, 41], every_n=-1)
    assert [next_keyframe([6, 30, 41], s) for s in steps] == [0, 1, 1, 1, 2, 2]
    with pytest.raises(ValueError):
        next_keyframe([6, 30, 41], 41)
