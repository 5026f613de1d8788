"""Checkpoints hold tensors and plain data, load without running code, and resume past a broken newest one."""

from __future__ import annotations

import os
import pickle
import random
import shutil

import numpy as np
import pytest
import torch

from sgr.checkpoint import (
    CheckpointError,
    checkpoint_paths,
    load_policy,
    newest_readable,
    read_checkpoint,
    rng_state,
    set_rng_state,
)


class _RunsCode:
    """Unpickling this calls ``os.system``: what a malicious checkpoint does."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _cli_args(synth_ds, run):
    return [
        "--dataset",
        str(synth_ds),
        "--preset",
        "smoke",
        "--encoder",
        "random",
        "--encoder-size",
        "64",
        "--points",
        "128",
        "--out",
        str(run),
        "--no-progress",
        "--threads",
        "1",
    ]


def test_a_checkpoint_whose_unpickling_runs_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "step_00000001.pt"
    torch.save({"step": 1, "config": {}, "model": {"w": torch.zeros(1)}, "payload": _RunsCode(str(marker))}, path)
    with pytest.raises(CheckpointError, match="refusing to unpickle"):
        read_checkpoint(path)
    with pytest.raises(CheckpointError, match="refusing to unpickle"):
        load_policy(path)
    assert not marker.exists()
    # the same with a plain pickle stream (not torch's zip format)
    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps(_RunsCode(str(marker))))
    with pytest.raises(CheckpointError):
        read_checkpoint(raw)
    assert not marker.exists()


def test_rng_state_round_trips_as_plain_data(tmp_path):
    torch.manual_seed(3)
    np.random.seed(4)
    random.seed(5)
    state = rng_state()
    torch.save(state, tmp_path / "rng.pt")
    expected = (torch.rand(3), np.random.rand(3), random.random())
    set_rng_state(torch.load(tmp_path / "rng.pt", weights_only=True))
    got = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(expected[0], got[0]) and np.array_equal(expected[1], got[1]) and expected[2] == got[2]
    # a format-1 checkpoint (numpy's state as an array) still reads and restores
    legacy = {
        "step": 1,
        "config": {},
        "model": {},
        "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
    }
    torch.save(legacy, tmp_path / "old.pt")
    expected = np.random.rand(2)
    set_rng_state(read_checkpoint(tmp_path / "old.pt")["rng"])
    assert np.array_equal(np.random.rand(2), expected)


def test_unreadable_checkpoints_are_named(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        read_checkpoint(tmp_path / "nope.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"junk\.pt is unreadable"):
        read_checkpoint(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not an sgr.train checkpoint"):
        read_checkpoint(tmp_path / "other.pt")


def test_resume_skips_a_truncated_newest_checkpoint(synth_ds, tmp_path, capsys):
    from sgr.train import main

    run = tmp_path / "run"
    assert main([*_cli_args(synth_ds, run), "--iters", "4", "--save-every", "2"]) == 0
    straight = tmp_path / "straight"
    shutil.copytree(run, straight)
    newest = checkpoint_paths(run)[-1][1]
    newest.write_bytes(newest.read_bytes()[:1000])  # a copy cut short
    warned = []
    step, path, _ = newest_readable(run, warn=warned.append)
    assert step == 2 and len(warned) == 1 and newest.name in warned[0]
    capsys.readouterr()
    assert main([*_cli_args(synth_ds, run), "--iters", "4", "--save-every", "2"]) == 0
    err = capsys.readouterr().err
    assert f"skipping checkpoint {newest}" in err and "resuming from" in err and "step 2" in err
    a = read_checkpoint(checkpoint_paths(straight)[-1][1])["model"]
    b = read_checkpoint(checkpoint_paths(run)[-1][1])["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)  # the same result as the uninterrupted run
    assert not [p for p in (run / "checkpoints").iterdir() if p.name.startswith(".")]

    # nothing readable left: one line, exit 2
    for _, p in checkpoint_paths(run):
        p.write_bytes(b"")
    assert main([*_cli_args(synth_ds, run), "--iters", "6", "--save-every", "2"]) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "no readable checkpoint" in err[0]
