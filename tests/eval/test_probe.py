"""``eval.probe``: does the instruction steer a policy; do its training and rollout paths agree."""

import numpy as np
import pytest

from eval.probe import main, steer
from sgr.data.action import KeyframeAction


def test_bad_input_is_one_line(tmp_path, capsys):
    for argv, msg in (
        (["steer", "--checkpoint", str(tmp_path / "none.pt"), "--task", "ReachTarget"], "does not exist"),
        (["steer", "--checkpoint", "x.pt", "--task", "OpenDoor"], "reach tasks"),
        (["steer", "--checkpoint", "x.pt", "--task", "ReachTarget", "--scenes", "0"], "at least 1"),
        (["paths", "--checkpoint", "x.pt", "--dataset", str(tmp_path / "nope")], "does not exist"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (argv, err)


@pytest.mark.render
def test_steer_tells_a_policy_that_reads_the_instruction_from_one_that_does_not():
    from eval.rollout import Evaluator

    ev = Evaluator("ReachTarget-v1", "seen")

    class Reads:  # the instructed ball when named, the first other ball otherwise
        def predict_action(self, obs):
            u = ev.env.unwrapped
            named = u.target_attributes[0] in obs["instruction"].split()
            pos = u.target.pose.p[0] if named else u.distractor_positions()[0, 0]
            return KeyframeAction(pos.numpy().astype(np.float32), np.array([0, 1, 0, 0], np.float32), 1, 0)

    class Blind:
        def predict_action(self, obs):
            return KeyframeAction(np.array([0.0, 0.0, 0.45], np.float32), np.array([0, 1, 0, 0], np.float32), 1, 0)

    try:
        reads = steer(Reads(), "ReachTarget-v1", 2, evaluator=ev)
        blind = steer(Blind(), "ReachTarget-v1", 2, evaluator=ev)
    finally:
        ev.close()
    assert reads["distinct"] == {"2": 2} and reads["instructed"] == 2
    assert all(sorted(set(r["by_name"].values())) == [0, 1] for r in reads["scenes"])
    assert len(reads["scenes"][0]["by_name"]) == 10  # every seen colour named
    assert blind["distinct"] == {"0": 2} and blind["instructed"] == 0


@pytest.mark.parametrize("method", ["pointnext-lfs", "peract"])
def test_paths_compares_the_training_and_rollout_predictions_on_the_same_samples(tmp_path, method):
    from eval.probe import paths
    from sgr.checkpoint import checkpoint_paths, load_policy
    from sgr.data.synthetic import write_synthetic_dataset
    from sgr.train import main as train

    ds = write_synthetic_dataset(tmp_path / "synth", 6, image_size=(64, 64), seed=3)
    run = tmp_path / "run"
    argv = ["--dataset", str(ds), "--method", method, "--preset", "smoke", "--points", "128"]
    assert train([*argv, "--iters", "2", "--save-every", "2", "--out", str(run), "--no-progress"]) == 0
    out = paths(load_policy(checkpoint_paths(run)[-1][1]), ds, 4)
    assert out["samples"] == 4
    assert all(np.isfinite(out[k]) for k in ("training_path_error_m", "rollout_path_error_m", "paths_apart_m"))
    # one observation path: the raw views give what the trainer's batch gives (0.0002 m apart when written)
    assert out["paths_apart_m"] < 0.01


@pytest.mark.parametrize("method", ["pointnext-lfs", "sgrv2", "peract"])
def test_heldout_is_the_trainers_batch_error_on_every_sample_without_augmentation(tmp_path, method):
    import torch

    from eval.probe import _evaluation_samples, heldout
    from sgr.checkpoint import checkpoint_paths, load_policy
    from sgr.data import keys
    from sgr.data.dataset import collate
    from sgr.data.synthetic import write_synthetic_dataset
    from sgr.train import main as train

    ds = write_synthetic_dataset(tmp_path / "synth", 6, image_size=(64, 64), seed=3)
    new = write_synthetic_dataset(tmp_path / "new", 5, image_size=(64, 64), seed=11)
    run = tmp_path / "run"
    argv = ["--dataset", str(ds), "--method", method, "--preset", "smoke", "--points", "128"]
    assert train([*argv, "--iters", "2", "--save-every", "2", "--out", str(run), "--no-progress"]) == 0
    policy = load_policy(checkpoint_paths(run)[-1][1])
    policy.train()  # the probe scores in eval mode and gives the policy back as it found it
    out = heldout(policy, new, batch_size=3)  # batches of 3, 3 and the rest: a mean over samples
    assert policy.training
    _, data = _evaluation_samples(policy, new)
    assert out["samples"] == len(data) > 3
    policy.eval()
    with torch.no_grad():
        batch = collate([data[(i, 0)] for i in range(len(data))])
        _, logs = policy(batch)
        pos = batch[keys.B_ACT_POS]
    assert out["trans_err_m"] == pytest.approx(logs["trans_err_m"], abs=1e-5)
    assert out["rot_acc"] == pytest.approx(logs["rot_acc"], abs=1e-5) and np.isfinite(out["loss"])
    assert heldout(policy, new, batch_size=3) == out  # no augmentation, no random draw: the same figure again
    assert out["trans_err_m"] > 0 and pos.shape == (len(data), 3)


def test_attributes_probes_the_target_attribute_from_features_and_from_colours(tmp_path, capsys):
    from eval.probe import attributes
    from sgr.data.synthetic import write_synthetic_dataset

    ds = write_synthetic_dataset(tmp_path / "synth", 48, image_size=(64, 64), seed=3, keyframes_per_episode=1)
    out = attributes(ds, encoder="random", radius=0.065, steps=200)  # spheres of up to 6 cm
    assert out["samples"] == 48 and out["held_out"] == 12 and len(out["classes"]) == 6
    assert out["points_median"] > 0
    # the synthetic target's colour is its attribute: its points' mean RGB names it in new episodes
    # (11 of 12 when written; chance is 2)
    assert out["rgb"]["held_out"] >= 0.75 > 3 * out["chance"]
    assert 0.0 <= out["features"]["held_out"] <= 1.0
    assert main(["attributes", "--dataset", str(ds), "--encoder", "random", "--radius", "0.065"]) == 0
    assert f"from their mean RGB: {out['rgb']['held_out']:.3f}" in capsys.readouterr().out
    # the encoder's input side sets the dense map's: 256 (the default) / 8 (the random encoder's stride)
    assert out["feature_hw"] == [32, 32]
    assert attributes(ds, encoder="random", radius=0.065, steps=2, encoder_size=128)["feature_hw"] == [16, 16]
    for argv, msg in (
        (["attributes", "--dataset", str(ds), "--encoder", "nope"], "unknown --encoder"),
        (["attributes", "--dataset", str(ds), "--radius", "0"], "--radius"),
        (["attributes", "--dataset", str(ds), "--encoder-size", "8"], "at least effnet-lite0's stride"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], (argv, err)
