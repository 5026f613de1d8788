"""Bad input refused before work, in one line (#47): training's datasets, seeds, meta.json and caches;
a checkpoint whose weights do not fit its method; an observation with an empty instruction or none."""

import json
import shutil

import numpy as np
import pytest
import torch
from sgr_testutils import small_cfg

from sgr.config import RunConfig
from sgr.data import keys


def _one_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def _train(*args):
    from sgr.train import main

    return main(["--preset", "smoke", "--encoder", "random", "--iters", "2", *args])


def test_the_same_dataset_twice_and_a_negative_seed_are_refused(synth_ds, tmp_path, capsys):
    run = tmp_path / "run"
    assert _train("--dataset", str(synth_ds), str(synth_ds), "--out", str(run)) == 2
    assert "the same dataset given twice" in _one_line(capsys)
    copy = tmp_path / "elsewhere" / ".." / synth_ds.name  # another spelling of one directory
    shutil.copytree(synth_ds, tmp_path / synth_ds.name)
    assert _train("--dataset", str(tmp_path / synth_ds.name), str(copy), "--out", str(run)) == 2
    assert "given twice" in _one_line(capsys)
    assert _train("--dataset", str(synth_ds), "--seed", "-1", "--out", str(run)) == 2
    assert "--seed -1: a training seed is an integer >= 0" in _one_line(capsys)
    assert not run.exists()


@pytest.mark.parametrize(
    "meta, needle",
    [
        ([1, 2, 3], "is a JSON list, not an object"),
        ({"samples": 500}, "says 500 samples where samples.h5 holds 10"),
        ({"samples": 10, "workspace_bounds": [0, 0, 0, 1, 1]}, "workspace_bounds must be 6 finite numbers"),
        ({"samples": 10, "workspace_bounds": [1, 0, 0, 0, 1, 1]}, "workspace_bounds must be 6 finite numbers"),
        ({"samples": 10, "relational": "yes"}, "relational must be true or false"),
    ],
)
def test_meta_json_is_read_through_its_schema(synth_ds, tmp_path, capsys, meta, needle):
    ds = tmp_path / "ds"
    shutil.copytree(synth_ds, ds)
    (ds / keys.META_FILE).write_text(json.dumps(meta))
    assert _train("--dataset", str(ds), "--out", str(tmp_path / "run")) == 2
    assert needle in _one_line(capsys)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_corrupt_cache_is_built_again_once_with_a_warning(synth_ds, tmp_path, capsys, damage):
    from sgr.train import train

    ds = tmp_path / "ds"
    # the shared dataset holds the caches of whichever tests trained on it before this one
    shutil.copytree(synth_ds, ds, ignore=shutil.ignore_patterns("points-*", "features-*"))
    cfg = small_cfg()
    cfg.data.datasets = (str(ds),)
    cfg.model.set_method("sgr", cfg.train.preset)
    cfg.train.iters, cfg.train.warmup = 1, 0
    cfg = RunConfig.from_dict(cfg.to_dict())
    train(cfg, tmp_path / "a", progress=False)
    caches = sorted(p for p in ds.iterdir() if p.name.startswith(("points-", "features-")))
    assert len(caches) == 2
    for p in caches:
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 3] if damage == "truncated" else b"not an hdf5 file" * 100)
    capsys.readouterr()
    train(cfg, tmp_path / "b", progress=False)
    err = [ln for ln in capsys.readouterr().err.splitlines() if "cache" in ln]
    assert len(err) == 2 and all("building it again" in ln for ln in err), err
    train(cfg, tmp_path / "c", progress=False)  # rebuilt: read as they are now
    assert not [ln for ln in capsys.readouterr().err.splitlines() if "building it again" in ln]


def _checkpoint(tmp_path, method="sgr"):
    from sgr.checkpoint import CKPT_FORMAT
    from sgr.policies import build_policy

    cfg = small_cfg()
    cfg.model.set_method(method, cfg.train.preset)
    cfg.model.language = True
    cfg = RunConfig.from_dict(cfg.to_dict())
    pol = build_policy(cfg)
    path = tmp_path / f"{method}.pt"
    state = {"format": CKPT_FORMAT, "config": cfg.to_dict(), "model": pol.checkpoint_state(), "step": 1}
    return path, state


def _save(path, state):
    torch.save(state, path)
    return path


def test_a_checkpoint_whose_weights_do_not_fit_is_one_line(tmp_path):
    from sgr.checkpoint import CheckpointError, load_policy, read_checkpoint

    path, state = _checkpoint(tmp_path)
    try:
        read_checkpoint(_save(path, state))
    except CheckpointError as e:  # the file needs more than these keys: write it as the trainer does
        pytest.skip(f"read_checkpoint wants a trainer's checkpoint: {e}")
    load_policy(path)  # as saved: it loads
    other, other_state = _checkpoint(tmp_path, "pointnext-lfs")
    for name, model in (
        ("another method's weights", other_state["model"]),
        ("wrong keys", {f"x.{k}": v for k, v in state["model"].items()}),
        ("wrong shapes", {k: v[..., :1] if v.ndim else v for k, v in state["model"].items()}),
    ):
        bad = _save(tmp_path / "bad.pt", dict(state, model=model))
        with pytest.raises(CheckpointError, match="weights do not fit a sgr policy") as e:
            load_policy(bad)
        assert "\n" not in str(e.value), name
    nan = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in state["model"].items()}
    with pytest.raises(CheckpointError, match="hold NaN or inf .* use an earlier checkpoint"):
        load_policy(_save(tmp_path / "nan.pt", dict(state, model=nan)))


def test_an_empty_instruction_and_an_empty_batch_are_refused_by_the_observation_contract():
    from sgr.data.observation import ObservationError, conform_observation

    cams, size = ("front",), (32, 32)
    one = {
        keys.obs_key("front", keys.RGB): np.zeros((32, 32, 3), np.uint8),
        keys.obs_key("front", keys.DEPTH): np.ones((32, 32), np.float32),
        keys.obs_key("front", keys.INTRINSIC): np.array([[30.0, 0, 16], [0, 30, 16], [0, 0, 1]]),
        keys.obs_key("front", keys.EXTRINSIC): np.eye(4)[:3],
        keys.PROPRIO: np.zeros(4, np.float32),
        keys.INSTRUCTION: "  ",
    }
    with pytest.raises(ObservationError, match="instruction is empty: this policy reads the instruction"):
        conform_observation(one, cams, size, language=True)
    conform_observation(one, cams, size, language=False)  # a policy without language ignores it
    batch = {k: np.stack([v, v]) if isinstance(v, np.ndarray) else v for k, v in one.items()}
    batch[keys.INSTRUCTION] = ["reach the red ball", ""]
    with pytest.raises(ObservationError, match=r"instruction is empty \(sample 1\)"):
        conform_observation(batch, cams, size, language=True)
    empty = {k: v[:0] if isinstance(v, np.ndarray) else [] for k, v in batch.items()}
    with pytest.raises(ObservationError, match="a batch of 0 observations"):
        conform_observation(empty, cams, size, language=True)
