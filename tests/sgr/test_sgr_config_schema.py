"""The stored configuration's versions: every format this project has written reads as it was meant.

Version 3 keeps one entry, ``model.policy``, of the run's method's own configuration class; versions
1 and 2 kept every method's section (``model.pointnet``, ``model.peract``, ``model.sgrv2``) in every
run. ``fixtures/v2_<method>.pt`` are tiny checkpoints written by the version-2 code (how:
``fixtures/make_stored_checkpoints.py``) with what they computed then; ``results/`` holds the
configurations of real version-2 runs.
"""

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from sgr.config import SCHEMA_VERSION, PointPolicyConfig, RunConfig, migrate, policy_config_class
from sgr.data.synthetic import synthetic_batch
from sgr.policies import get_method

REPO = Path(__file__).resolve().parents[2]
FIXTURES = Path(__file__).parent / "fixtures"
STORED = sorted(FIXTURES.glob("v2_*.pt"))


def test_there_are_stored_checkpoints():
    assert {p.stem for p in STORED} == {"v2_sgr", "v2_sgrv2", "v2_peract", "v2_pointnext-lfs"}


@pytest.mark.parametrize("path", STORED, ids=lambda p: p.stem)
def test_a_version_2_checkpoint_loads_and_computes_what_it_did(path, tmp_path):
    from sgr.checkpoint import load_policy

    stored = torch.load(path, weights_only=True)
    assert stored["config"]["schema_version"] == 2 and "policy" not in stored["config"]["model"]
    policy = load_policy(path)
    method = stored["config"]["model"]["method"]
    assert policy.cfg.model.method == method and policy.cfg.schema_version == SCHEMA_VERSION
    batch = synthetic_batch(policy.cfg, get_method(method), 2, seed=0, image_hw=(64, 64))
    with torch.no_grad():
        out = policy.head_outputs(policy.encode(batch))
    for k, v in stored["expected"].items():  # the fixture's machine may pick other CPU kernels (AVX2, AVX-512)
        torch.testing.assert_close(out[k], v, rtol=1e-5, atol=1e-6, msg=k)
    # written again by today's code (version 3), it loads to the same policy
    torch.save({"step": 0, "config": policy.cfg.to_dict(), "model": policy.checkpoint_state()}, tmp_path / "v3.pt")
    again = load_policy(tmp_path / "v3.pt")
    assert again.cfg == policy.cfg and again.cfg.to_dict()["schema_version"] == SCHEMA_VERSION
    with torch.no_grad():
        out2 = again.head_outputs(again.encode(batch))
    assert all(torch.equal(out2[k], out[k]) for k in stored["expected"])


def _stored_runs():
    return sorted(REPO.glob("results/*/*/train-config*.json"))


@pytest.mark.parametrize(
    "method", ["sgr", "sgrv2", "peract", "pointnext-lfs", "sgr-rgb-points", "densefusion", "clip-2d"]
)
def test_a_version_2_run_configuration_keeps_its_methods_settings(method):
    """A committed run's ``train-config.json`` (version 2): its method's own section becomes
    ``model.policy`` field for field; the other methods' sections go."""
    paths = [p for p in _stored_runs() if json.loads(p.read_text())["model"]["method"] == method]
    assert paths, f"no committed run of {method}"
    old = json.loads(paths[0].read_text())
    assert old["schema_version"] == 2
    cfg = RunConfig.from_stored(old)
    d = cfg.to_dict()["model"]
    assert not {"pointnet", "peract", "sgrv2"} & set(d)
    assert type(cfg.model.policy) is policy_config_class(method)
    own = json.loads(json.dumps(d["policy"]))  # as stored: lists, not tuples
    if method in ("sgrv2", "peract"):
        section = old["model"][method]
        assert {k: own[k] for k in section} == section
        if method == "peract":  # its head's sizes were the shared point network's
            assert own["head_mlps"] == old["model"]["pointnet"]["head_mlps"]
    else:
        assert type(cfg.model.policy) is PointPolicyConfig
        assert own["pointnet"] == old["model"]["pointnet"]
    # everything else the same
    rest = {k: v for k, v in old["model"].items() if k not in ("pointnet", "peract", "sgrv2")}
    assert json.loads(json.dumps({k: d[k] for k in rest})) == rest


def test_a_version_1_configuration_pools_every_vote():
    """Version 1 (no version, no ``vote_radius``): SGRv2 read the mean of every vote."""
    path = next(p for p in _stored_runs() if json.loads(p.read_text())["model"]["method"] == "sgrv2")
    old = json.loads(path.read_text())
    del old["schema_version"], old["model"]["sgrv2"]["vote_radius"]
    cfg = RunConfig.from_stored(old)
    assert cfg.model.policy.vote_radius == 0.0
    assert migrate(old)["schema_version"] == SCHEMA_VERSION and "schema_version" not in old
    assert RunConfig.from_stored(cfg.to_dict()) == cfg


def test_a_policy_entry_of_another_class_or_field_is_refused_in_one_line():
    from sgr.config import preset

    d = preset("smoke", "sgrv2").to_dict()
    d["model"]["policy"]["voxel_size"] = 40
    with pytest.raises(ValueError, match=r"model.policy: sgrv2's SGRv2Config has no field\(s\) voxel_size"):
        RunConfig.from_dict(d)
    cfg = preset("smoke", "sgr")
    cfg.model.method = "sgrv2"  # switched without its settings
    with pytest.raises(ValueError, match="takes a SGRv2Config .*set_method"):
        RunConfig.from_dict({**cfg.to_dict(), "model": dataclasses.asdict(cfg.model) | {"policy": cfg.model.policy}})
    cfg.model.set_method("sgrv2", "smoke")
    assert RunConfig.from_dict(cfg.to_dict()).model.policy == policy_config_class("sgrv2").preset("smoke")
