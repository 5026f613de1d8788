"""KeyframeActionWrapper: ManiSkill's own PickCube solved with four keyframes, frames, bad input."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import sapien

from maniskill_tasks.keyframe import KeyframeActionWrapper, scene_points
from maniskill_tasks.planner import down_pose


@pytest.fixture(scope="module")
def pick_cube():
    import mani_skill.envs  # noqa: F401  (registers PickCube-v1)

    env = KeyframeActionWrapper(gym.make("PickCube-v1", obs_mode="state", control_mode="pd_joint_pos"))
    yield env
    env.close()


def _keyframes(base) -> list[np.ndarray]:
    """Pre-grasp above the cube (RRTConnect), down to it (screw), close, carry to the goal (screw)."""
    cube = base.cube.pose.sp
    w, x, y, z = cube.q
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    yaw = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4  # the cube is square: the turn nearest the gripper's
    q = down_pose(cube.p, yaw).q
    goal = base.goal_site.pose.sp.p
    return [
        np.r_[cube.p + [0, 0, 0.05], q, 1, 0],
        np.r_[cube.p, q, 1, 1],
        np.r_[cube.p, q, 0, 1],
        np.r_[goal, q, 0, 1],
    ]


def test_pick_cube_is_solved_with_four_keyframes(pick_cube):
    env = pick_cube
    wins = []
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        assert info["plan_failed"] is None and env.gripper_open == 1
        for k in _keyframes(env.unwrapped):
            obs, reward, terminated, truncated, info = env.step(k)
            assert info["plan_failed"] is None, info["plan_failed"]
        wins.append(bool(info["success"]))
        assert reward == float(info["success"]) and terminated == info["success"] and not truncated
        assert env.gripper_open == 0 and info["keyframes"] == 4
    assert sum(wins) >= 4, wins


def test_base_frame_is_the_robot_base(pick_cube):
    env = pick_cube
    base_env = KeyframeActionWrapper(env.env, frame="base")
    base_env.solver = env.solver  # one planner for the env
    base_env.reset(seed=0)
    robot = base_env.unwrapped.agent.robot.pose.sp
    for k in _keyframes(base_env.unwrapped):
        local = robot.inv() * sapien.Pose(p=k[:3], q=k[3:7])
        _, _, _, _, info = base_env.step(np.r_[local.p, local.q, k[7:]])
        assert info["plan_failed"] is None
    assert info["success"]
    tcp = base_env.unwrapped.agent.tcp.pose.sp.p
    assert np.linalg.norm(tcp - base_env.unwrapped.goal_site.pose.sp.p) < 0.03


def test_a_failed_plan_is_reported_not_raised(pick_cube):
    env = pick_cube
    env.reset(seed=0)
    q = down_pose([0, 0, 0]).q
    obs, reward, terminated, truncated, info = env.step(np.r_[2.0, 0.0, 0.3, q, 1, 0])  # 2.6 m from the base
    assert info["plan_error"] == "PlanningFailed" and "out of reach" in info["plan_failed"]
    assert terminated and reward == 0.0
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.r_[-0.615, 0.0, 0.2, q, 1, 0])  # within reach, inside the robot
    assert info["plan_error"] == "PlanningFailed" and "no RRTConnect path" in info["plan_failed"]
    _, _, terminated, _, info = env.step(np.r_[np.nan, 0.0, 0.3, q, 1, 0])
    assert info["plan_error"] == "FloatingPointError" and terminated
    with pytest.raises(ValueError, match="9 numbers"):
        env.step(np.zeros(7))


@pytest.mark.parametrize("x", [10.0, 0.3])
def test_a_far_screw_move_fails_in_bounded_time(pick_cube, x):
    """A collision-ignoring keyframe far out of reach (10 m) fails before any plan; one at the edge of
    the arm's reach (0.92 m from the shoulder), where mplib's screw planner wanders for thousands of
    steps (it never returned from 10 m), fails on the move's step budget, before the arm moves."""
    import time

    env = pick_cube
    env.reset(seed=0)
    qpos = env.unwrapped.agent.robot.get_qpos().clone()
    t0 = time.perf_counter()
    _, reward, terminated, _, info = env.step(np.r_[x, 0.0, 0.3, down_pose([0, 0, 0]).q, 1, 1])
    assert time.perf_counter() - t0 < 60  # unbounded before: no return in 280 s
    assert terminated and reward == 0.0 and info["plan_error"] == "PlanningFailed"
    assert ("out of reach" if x > 1 else "MAX_MOVE_STEPS") in info["plan_failed"]
    assert (env.unwrapped.agent.robot.get_qpos() - qpos).abs().max() < 1e-3  # the arm never moved


def test_screw_plans_stop_at_their_joint_step_budget(pick_cube, monkeypatch):
    import maniskill_tasks.planner as planner

    env = pick_cube
    env.reset(seed=0)
    target = env.unwrapped.agent.tcp.pose.sp.p + [0.0, 0.25, 0.0]
    monkeypatch.setattr(planner, "SCREW_MAX_ITERS", 2)  # a 25 cm move takes more
    _, _, _, _, info = env.step(np.r_[target, down_pose([0, 0, 0]).q, 1, 1])
    assert "within 2 joint steps" in info["plan_failed"]
    assert env.solver.mp.planner.pinocchio_model.__class__.__name__ != "_ScrewBudget"  # restored
    monkeypatch.undo()
    _, _, _, _, info = env.step(np.r_[target, down_pose([0, 0, 0]).q, 1, 1])
    assert info["plan_failed"] is None


@pytest.mark.parametrize(
    "flags, bad",
    [
        ((np.nan, 0), "gripper open=nan"),
        ((-np.inf, 0), "gripper open=-inf"),
        ((2.0, 0), "gripper open=2.0"),
        ((1, np.nan), "ignore collisions=nan"),
        ((1, -0.5), "ignore collisions=-0.5"),
    ],
)
def test_bad_flags_fail_the_plan(pick_cube, flags, bad):
    env = pick_cube
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.r_[0.0, 0.0, 0.3, down_pose([0, 0, 0]).q, flags])
    assert terminated and info["plan_error"] == "ValueError" and bad in info["plan_failed"]
    assert env.gripper_open == 1  # a NaN gripper value once closed the gripper


def test_bad_envs_are_refused():
    import mani_skill.envs  # noqa: F401

    env = gym.make("PickCube-v1", obs_mode="state", control_mode="pd_ee_delta_pose")
    with pytest.raises(ValueError, match="control_mode='pd_joint_pos'"):
        KeyframeActionWrapper(env)
    env.close()
    env = gym.make("PickCube-v1", obs_mode="state", control_mode="pd_joint_pos")
    with pytest.raises(ValueError, match="frame='tool'"):
        KeyframeActionWrapper(env, frame="tool")
    with pytest.raises(ValueError, match="obstacles='walls'"):
        KeyframeActionWrapper(env, obstacles="walls")
    env.close()


def test_scene_obstacles_are_avoided_by_rrtconnect(pick_cube):
    """With ``obstacles="scene"`` mplib checks the arm against the scene's point cloud: a pose in
    the table has no RRTConnect path (without them the arm is sent into it), a pose above the
    cube still has one, and the points cover the cube but not the robot."""
    scene = KeyframeActionWrapper(pick_cube.env, obstacles="scene")
    scene.solver = pick_cube.solver
    base = scene.unwrapped
    scene.reset(seed=0)
    cube = base.cube.pose.sp.p
    pts = scene_points(base)
    on_cube = (np.linalg.norm(pts - cube, axis=1) < 0.0355) & (pts[:, 2] > 0.005)  # above the table top
    assert on_cube.sum() >= 50
    links = np.stack([link.pose.sp.p for link in base.agent.robot.links])
    assert np.linalg.norm(pts[:, None] - links[None], axis=2).min() > 0.03
    q = down_pose([0, 0, 0]).q
    in_table = np.r_[cube[:2] + [0, 0.1], -0.03, q, 1, 0]
    _, _, terminated, _, info = scene.step(in_table)
    assert terminated and "no RRTConnect path" in info["plan_failed"]
    scene.reset(seed=0)
    _, _, _, _, info = scene.step(np.r_[cube + [0, 0, 0.08], q, 1, 0])
    assert info["plan_failed"] is None
    assert np.linalg.norm(base.agent.tcp.pose.sp.p - (cube + [0, 0, 0.08])) < 0.01
    pick_cube.reset(seed=0)  # the same pose without scene obstacles: planned, and the arm hits the table
    _, _, _, _, info = pick_cube.step(in_table)
    assert info["plan_failed"] is None and base.agent.tcp.pose.sp.p[2] > -0.02


@pytest.mark.e2e
def test_imports_without_sgr():
    code = (
        "import sys, maniskill_tasks.keyframe\n"
        "bad = sorted(m for m in sys.modules if m == 'sgr' or m.startswith('sgr.'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_blind_fast_steps_run_the_same_physics():
    """RenderOnDemand's fast blind step (control step only: no evaluate, no reward) leaves every body
    exactly where ManiSkill's whole step leaves it and counts the step; a wrapper it does not know
    (a recorder writes every step) keeps the whole step."""
    import maniskill_tasks  # noqa: F401
    from maniskill_tasks.wrappers import RenderOnDemand

    env = gym.make(
        "ReachShape-v1", obs_mode="rgb+depth", control_mode="pd_joint_pos", cameras=("front",), camera_size=32
    )
    w = RenderOnDemand(env)
    assert w.fast_steps and not RenderOnDemand(gym.Wrapper(env)).fast_steps

    def stepped(fast: bool):
        w.fast_steps = fast
        w.reset(seed=3)
        base = w.unwrapped
        q0 = base.agent.robot.get_qpos()[0].cpu().numpy()
        for i in range(12):
            out = w.step(np.r_[q0[:7] + 0.02 * (i + 1), 0.04 if i < 6 else -0.01])
        state = base.get_state_dict()
        flat = {k: v.cpu().numpy().copy() for k, v in state["actors"].items()}
        flat.update({f"art/{k}": v.cpu().numpy().copy() for k, v in state["articulations"].items()})
        return flat, int(base.elapsed_steps[0]), out

    try:
        fast, n_fast, out = stepped(True)
        full, n_full, _ = stepped(False)
    finally:
        env.close()
    assert n_fast == n_full == 12 and out == ({}, 0.0, False, False, {})
    assert fast.keys() == full.keys()
    for k in full:
        np.testing.assert_array_equal(fast[k], full[k], err_msg=k)


def test_rrt_solves_its_goal_ik_once_with_the_goals_of_mplibs_second(pick_cube):
    """mplib 0.1.1's plan_qpos_to_pose solves the same IK twice and plans to the second's goals;
    under _ik_once the first is only its random draws, so the one solve returns what the second did."""
    import ctypes

    from maniskill_tasks.planner import _ik_once

    pick_cube.reset(seed=5)
    planner = pick_cube.solver.mp.planner
    goal = np.r_[0.45, 0.05, 0.25, 0, 1, 0, 0]  # base frame, pointing down
    q = pick_cube.unwrapped.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    libc = ctypes.CDLL(None)

    def draws():
        return [planner.pinocchio_model.get_random_configuration() for _ in range(3)]

    libc.srand(7)
    first = draws()
    libc.srand(7)
    again = draws()
    if not all(np.array_equal(a, b) for a, b in zip(first, again)):
        pytest.skip("pinocchio's random configurations do not come from libc's rand() here")
    libc.srand(7)
    planner.IK(goal, q.copy())
    _, second = planner.IK(goal, q.copy())
    libc.srand(7)
    with _ik_once(planner):
        status, skipped = planner.IK(goal, q.copy())
        _, once = planner.IK(goal, q.copy())
    assert "IK" not in vars(planner)  # the planner's own IK again
    assert status == "Success" and skipped == []
    assert len(once) == len(second) > 0
    for a, b in zip(once, second):
        np.testing.assert_array_equal(a, b)


def test_a_task_with_its_own_step_keeps_it():
    from maniskill_tasks.reach_shape import ReachShapeEnv
    from maniskill_tasks.wrappers import _plain_step

    class Own(ReachShapeEnv):
        def step(self, action):  # pragma: no cover - never called
            raise AssertionError

    assert _plain_step(object.__new__(ReachShapeEnv)) and not _plain_step(object.__new__(Own))


def test_half_turn_tries_a_target_without_a_path_once_more_turned_half_about_the_approach_axis(pick_cube):
    """A down pose at 220 degrees of yaw needs the wrist past its limit (no screw path); turned 180
    degrees about the TCP's z it is the same grasp within reach. Off by default."""
    from maniskill_tasks.keyframe import half_turned

    env, p = pick_cube, np.array([0.0, 0.1, 0.2])
    q = down_pose(p, np.radians(220)).q
    assert np.allclose(half_turned(half_turned(q)), -q)  # a full turn: the same rotation
    from eval.protocol.records import _half_turned  # the failure table's plain-Python twin

    assert np.allclose(_half_turned(list(q)), half_turned(q))
    env.reset(seed=0)
    info = env.execute(np.r_[p, q, 1, 1])
    assert info["plan_error"] == "PlanningFailed" and not info["half_turned"]
    env.half_turn = True
    try:
        env.reset(seed=0)
        info = env.execute(np.r_[p, q, 1, 1])
        assert info["plan_failed"] is None and info["half_turned"]
        tcp = env.unwrapped.agent.tcp.pose.sp
        assert abs(float(np.dot(tcp.q, half_turned(q)))) > np.cos(np.radians(2.5))  # within 5 degrees
        env.reset(seed=0)
        info = env.execute(np.r_[p, down_pose(p, 0.0).q, 1, 1])  # reachable as it is: not turned
        assert info["plan_failed"] is None and not info["half_turned"]
    finally:
        env.half_turn = False
