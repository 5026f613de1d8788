"""Every registered task: reset, step, observations, seeding, language, splits, solutions."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import maniskill_tasks
from maniskill_tasks.attributes import SEEN_COLORS, SEEN_SHAPES, UNSEEN_COLORS, UNSEEN_SHAPES
from maniskill_tasks.base import CAMERAS, SGRViews

pytestmark = pytest.mark.render


def _make(env_id, **kw):
    kw.setdefault("obs_mode", "none")
    return gym.make(env_id, control_mode="pd_joint_pos", **kw)


@pytest.mark.parametrize("env_id", maniskill_tasks.TASKS)
def test_reset_step_rgbd_four_cameras(env_id):
    env = _make(env_id, obs_mode="rgb+depth+segmentation")
    obs, _ = env.reset(seed=3)
    assert tuple(obs["sensor_data"]) == CAMERAS
    # int16 millimetre depth cannot hold a surface past 32.767 m: no camera may see that far
    assert all(s.config.far <= 32.767 for s in env.unwrapped._sensors.values())
    for cam in CAMERAS:
        data = obs["sensor_data"][cam]
        assert data["rgb"].shape == (1, 128, 128, 3) and data["rgb"].dtype == torch.uint8
        assert data["depth"].shape == (1, 128, 128, 1)
        assert (data["depth"] > 0).float().mean() > 0.5, f"{cam} sees mostly nothing"
        assert "intrinsic_cv" in obs["sensor_param"][cam] and "extrinsic_cv" in obs["sensor_param"][cam]
    qpos = env.unwrapped.agent.robot.get_qpos()[0, :8].cpu().numpy()
    obs, rew, term, trunc, info = env.step(qpos)
    assert "success" in info and info["success"].shape == (1,)
    assert torch.isfinite(torch.as_tensor(rew)).all()
    u = env.unwrapped
    assert len(u.instructions) == 1 and isinstance(u.instructions[0], str) and u.instructions[0]
    assert len(u.target_attributes) == 1 and u.target_attributes[0] in u.instructions[0]
    env.close()


@pytest.mark.parametrize("env_id", maniskill_tasks.TASKS)
def test_pointcloud_mode(env_id):
    env = _make(env_id, obs_mode="pointcloud")
    obs, _ = env.reset(seed=0)
    xyzw = obs["pointcloud"]["xyzw"]
    assert xyzw.shape == (1, 4 * 128 * 128, 4)
    env.close()


@pytest.mark.parametrize("env_id", maniskill_tasks.TASKS)
def test_seeding_fixes_the_episode(env_id):
    env = _make(env_id)
    states = []
    for seed in (5, 5, 6):
        env.reset(seed=seed)
        states.append((env.unwrapped.get_state().cpu().numpy(), list(env.unwrapped.instructions)))
    assert np.allclose(states[0][0], states[1][0]) and states[0][1] == states[1][1]
    assert not np.allclose(states[0][0], states[2][0])
    env.close()


@pytest.mark.parametrize("env_id", maniskill_tasks.GENERALIZATION_TASKS)
def test_splits_draw_disjoint_targets(env_id):
    seen_pool, unseen_pool = (SEEN_SHAPES, UNSEEN_SHAPES) if env_id == "ReachShape-v1" else (SEEN_COLORS, UNSEEN_COLORS)
    assert not set(seen_pool) & set(unseen_pool)
    for split, pool in (("seen", seen_pool), ("unseen", unseen_pool)):
        env = _make(env_id, split=split)
        drawn = set()
        for seed in range(12):
            env.reset(seed=seed)
            drawn.add(env.unwrapped.target_attributes[0])
        assert drawn <= set(pool), (split, drawn)
        assert len(drawn) > 1
        env.close()


@pytest.mark.parametrize("env_id", ["ReachTarget-v1", "ReachShape-v1"])
def test_distractor_positions_are_where_the_solution_would_reach_each_other_object(env_id):
    env = _make(env_id)
    u = env.unwrapped
    for seed in range(3):
        env.reset(seed=seed)
        others = u.distractor_positions()
        if env_id == "ReachTarget-v1":
            assert others.shape == (1, 2, 3)
            assert torch.allclose(others[0], torch.stack([b.pose.p[0] for b in u.balls[1:]]))
            target = u.target.pose.p[0]
        else:
            assert others.shape == (1, 4, 3)
            target = u.target_hover_point()[0]
            centres = torch.stack([s.pose.p[0] for k, s in enumerate(u.shapes) if k != int(u.target_index[0])])
            assert float((others[0, :, :2] - centres[:, :2]).norm(dim=-1).max()) < 0.06  # over each other shape
            assert torch.all(others[0, :, 2] > centres[:, 2])
        # never the target, and far beyond the 0.05 m that names a wrong object
        assert float((others[0] - target).norm(dim=-1).min()) > 0.08
    env.close()
    assert SGRViews.distractor_positions(u) is None  # the default: no such objects


@pytest.mark.parametrize("env_id", maniskill_tasks.GENERALIZATION_TASKS)
def test_instructed_position_is_the_named_object(env_id):
    env = _make(env_id)
    u = env.unwrapped
    for seed in range(4):
        env.reset(seed=seed)
        named = u.instructed_position()
        assert named.shape == (1, 3)
        # one of the scene's objects sits there and the success test is about that one
        if env_id == "ReachTarget-v1":
            objects = [b.pose.p for b in u.balls]
        elif env_id == "ReachShape-v1":
            objects = [s.pose.p for s in u.shapes]
        else:
            objects = [t.pose.p for t in u.targets]
        dists = torch.stack([(o - named).norm(dim=-1)[0] for o in objects])
        assert float(dists.min()) < 1e-6 and int((dists < 1e-3).sum()) == 1
        if env_id == "ReachTarget-v1":  # the ball the success test measures against
            assert torch.allclose(named, u.target.pose.p)
        if env_id == "SlideBlockToColorTarget-v1":
            assert torch.allclose(named, u.target_pose().p)
    env.close()


def test_camera_kwargs_single_view_and_size():
    env = _make("ReachShape-v1", obs_mode="rgb+depth", cameras=("front",), camera_size=64)
    obs, _ = env.reset(seed=0)
    assert list(obs["sensor_data"]) == ["front"]
    assert obs["sensor_data"]["front"]["rgb"].shape == (1, 64, 64, 3)
    env.close()
    with pytest.raises(ValueError, match="cameras="):
        _make("ReachShape-v1", cameras=("top",))
    with pytest.raises(ValueError, match="split="):
        _make("ReachShape-v1", split="novel")


def test_resolve_task_names_choices():
    assert maniskill_tasks.resolve_task("ReachShape") == "ReachShape-v1"
    with pytest.raises(ValueError, match="ReachShape"):
        maniskill_tasks.resolve_task("ReachShapes")


@pytest.mark.parametrize("env_id", maniskill_tasks.TASKS)
def test_solution_succeeds(env_id):
    from demos.solutions import SOLUTIONS
    from maniskill_tasks.planner import Solver

    env = _make(env_id)
    env.reset(seed=0)
    solver = Solver(env)
    wins = 0
    for seed in range(5):
        env.reset(seed=seed)
        solver.begin()
        SOLUTIONS[env_id](env, solver)
        wins += solver.success()
        assert solver.keyframes and solver.keyframes[-1].step > 0
        # the crop the datasets record holds every target the policy must reach
        box = np.asarray(env.unwrapped.WORKSPACE_BOUNDS)
        outside = [k.pos for k in solver.keyframes if not ((box[:3] <= k.pos) & (k.pos <= box[3:])).all()]
        assert not outside, f"seed {seed}: keyframes {outside} outside WORKSPACE_BOUNDS {box.tolist()}"
    env.close()
    assert wins >= 4


@pytest.mark.slow
@pytest.mark.parametrize("env_id", maniskill_tasks.TASKS)
@pytest.mark.parametrize("seed_start", [0, 5000], ids=["seeds0-99", "seeds5000-5099"])
def test_solution_rate_100_seeds(env_id, seed_start, tmp_path):
    """At least 95 of 100 seeds, on the range the solutions were developed on and on one they were not."""
    from demos.generate import GenerateConfig, generate

    cfg = GenerateConfig(env_id, num=100, seed_start=seed_start, max_attempts=100)
    summary = generate(cfg, tmp_path, progress=False)
    assert summary["succeeded"] >= 95, summary["failed_seeds"]


def test_every_task_has_a_solution_and_docstring():
    from demos.solutions import SOLUTIONS

    assert set(SOLUTIONS) == set(maniskill_tasks.TASKS)
    from mani_skill.utils.registration import REGISTERED_ENVS

    for env_id in maniskill_tasks.TASKS:
        cls = REGISTERED_ENVS[env_id].cls
        for section in ("Task Description", "Randomizations", "Success Conditions"):
            assert section in (cls.__doc__ or ""), (env_id, section)
