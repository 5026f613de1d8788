import numpy as np
import pytest

from eval.rollout import Evaluator, PlannerKeyframePolicy
from sgr.data.action import KeyframeAction

pytestmark = pytest.mark.render


class Constant:
    def __init__(self, pos, quat=(0.0, 1.0, 0.0, 0.0), ignore=0):
        self.act = KeyframeAction(np.asarray(pos, np.float32), np.asarray(quat, np.float32), 1, ignore)
        self.seen = []

    def predict_action(self, obs):
        self.seen.append(obs)
        return self.act


@pytest.fixture(scope="module")
def evaluator():
    ev = Evaluator("ReachShape-v1")
    yield ev
    ev.close()


def test_planner_keyframes_solve_the_task(evaluator):
    policy = PlannerKeyframePolicy("ReachShape-v1")
    results = [evaluator.run(policy, seed) for seed in (5000, 5001)]
    assert all(r.success for r in results), results
    assert all(r.decisions == 1 and r.failure_reason is None for r in results)


def test_observation_matches_dataset_layout(evaluator):
    policy = Constant([0.0, 0.0, 0.3])
    evaluator.run(policy, 7)
    obs = policy.seen[0]
    assert obs["obs/front/rgb"].shape == (128, 128, 3) and obs["obs/front/rgb"].dtype == np.uint8
    assert obs["obs/hand_camera/depth"].dtype == np.float32
    assert obs["proprio"].shape == (4,) and obs["proprio"][3] == 1.0
    assert isinstance(obs["instruction"], str) and obs["instruction"]
    assert len(policy.seen) == evaluator.max_decisions  # never succeeds: uses every decision
    assert policy.seen[1]["proprio"][3] < 1.0


def test_every_decision_s_keyframe_is_recorded(evaluator):
    res = evaluator.run(Constant([0.0, 0.0, 0.3]), 7)
    assert len(res.actions) == res.decisions == evaluator.max_decisions
    assert res.actions[0] == [0.0, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]
    assert res.to_dict()["actions"] == res.actions  # into episodes.jsonl
    res = evaluator.run(Constant([np.nan, 0.0, 0.2]), 8)
    assert res.actions[0][:3] == [None, 0.0, 0.2]  # JSON has no NaN
    # the other shapes' positions, for the wrong-object count
    assert len(res.distractors) == 4 and all(len(p) == 3 for p in res.distractors)
    assert res.to_dict()["distractors"] == res.distractors


def test_unreachable_and_nan_actions_fail_with_reason(evaluator):
    res = evaluator.run(Constant([3.0, 3.0, 3.0]), 8)
    assert not res.success and "plan failed" in res.failure_reason
    res = evaluator.run(Constant([np.nan, 0.0, 0.2]), 8)
    assert not res.success and "non-finite" in res.failure_reason


def test_oracle_solves_maniskills_pick_cube_through_the_keyframe_wrapper():
    """ManiSkill's solution's keyframes (by the heuristic), executed by the rollout's wrapper, solve the task."""
    ev = Evaluator("PickCubeSGR-v1", cameras=("front",), camera_size=32, obstacles="scene")
    assert ev.env.obstacles == "scene"  # its moves are screw moves, which never check the scene
    oracle = PlannerKeyframePolicy("PickCubeSGR-v1")
    try:
        wins = sum(ev.run(oracle, seed).success for seed in range(2_000_000, 2_000_004))
    finally:
        ev.close()
        oracle.close()
    assert wins >= 3


class Raises(Constant):
    def __init__(self, exc):
        super().__init__([0.0, 0.0, 0.3])
        self.exc = exc

    def predict_action(self, obs):
        raise self.exc


def test_what_is_not_the_policys_doing_is_an_error_not_a_failure(evaluator, monkeypatch):
    from sgr.data.observation import ObservationError

    res = evaluator.run(Raises(ObservationError("obs/front/depth: bad")), 9)
    assert res.error == "ObservationError at decision 1: obs/front/depth: bad"
    assert not res.success and res.failure_reason is None
    res = evaluator.run(Raises(FloatingPointError("NaN translation")), 9)  # the policy's own: a failure
    assert res.error is None and res.failure_reason == "FloatingPointError at decision 1: NaN translation"

    observe, calls = evaluator.env.observe, []

    def lost(*a, **k):  # reset's observation renders; the next one fails
        calls.append(1)
        if len(calls) > 1:
            raise RuntimeError("the renderer lost its device")
        return observe(*a, **k)

    monkeypatch.setattr(evaluator.env, "observe", lost)
    res = evaluator.run(Constant([0.0, 0.0, 0.3]), 9)  # decision 1 plans; decision 2 cannot observe
    assert res.error == "RuntimeError at decision 2: the renderer lost its device" and res.failure_reason is None


def test_an_episode_past_its_time_limit_fails_with_its_own_reason(evaluator, monkeypatch):
    import time

    class Slow(Constant):
        def predict_action(self, obs):
            time.sleep(5)
            return self.act

    monkeypatch.setattr(evaluator, "time_limit", 0.5)
    t0 = time.perf_counter()
    res = evaluator.run(Slow([0.0, 0.0, 0.3]), 9)
    assert time.perf_counter() - t0 < 4.5
    assert not res.success and res.error is None
    assert res.failure_reason == "time limit at decision 1: ran past 0.5 s"
    monkeypatch.undo()
    assert evaluator.run(PlannerKeyframePolicy("ReachShape-v1"), 5000).success  # no alarm left behind
