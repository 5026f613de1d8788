"""The method registry: every registered method is its own network."""

import pytest
from sgr_testutils import small_cfg

from sgr.policies import build_policy, get_method, method_names


def _signature(policy):
    """Architecture fingerprint: parameter and buffer names with their shapes, and the class."""
    return (type(policy).__name__, tuple(sorted((k, tuple(v.shape)) for k, v in policy.state_dict().items())))


@pytest.mark.parametrize("language", [False, True])
def test_every_registered_method_builds_a_different_network(language):
    sigs = {}
    for m in method_names():
        if get_method(m).weights:  # r3m, pointnext-ulip: need weights no package ships
            continue
        cfg = small_cfg()
        cfg.model.set_method(m, cfg.train.preset)
        cfg.model.language = language
        sigs[m] = _signature(build_policy(cfg))
    seen = {}
    for m, s in sigs.items():
        assert s not in seen, f"{m} builds the same network as {seen.get(s)}"
        seen[s] = m


def test_semantic_branch_flag_is_what_each_method_builds():
    """MethodSpec.semantic_branch (which methods --feat-drop applies to) is read from the built network,
    and the drop reaches it from the configuration."""
    from sgr.nn.semantic import SemanticBranch

    for m in method_names():
        if get_method(m).weights:
            continue
        cfg = small_cfg()
        cfg.model.set_method(m, cfg.train.preset)
        cfg.augment.feat_drop = 0.3 if get_method(m).semantic_branch else 0.0
        branches = [mod for mod in build_policy(cfg).modules() if isinstance(mod, SemanticBranch)]
        assert bool(branches) == get_method(m).semantic_branch, m
        assert all(b.feat_drop == 0.3 for b in branches), m
    # --feat-drop's help and refusals derive this set; the prose of AugmentConfig.feat_drop (sgr/config.py)
    # and docs/training.md names it too: a method added here needs those two lines
    assert {m for m in method_names() if get_method(m).semantic_branch} == {
        "sgr",
        "sgr-rgb-points",
        "sgrv2",
        "densefusion",
    }


def test_sgr_is_the_papers_sgr_without_colour_in_the_points():
    cfg = small_cfg()
    cfg.model.set_method("sgr", cfg.train.preset)
    pol = build_policy(cfg)
    assert pol.point_features.rgb is None
    cfg.model.set_method("sgr-rgb-points", cfg.train.preset)
    assert build_policy(cfg).point_features.rgb is not None


def test_language_reaches_the_points_of_pointnext_lfs():
    cfg = small_cfg()
    cfg.model.set_method("pointnext-lfs", cfg.train.preset)
    cfg.model.language = True
    assert build_policy(cfg).point_features.text is not None
    cfg.model.language = False
    assert build_policy(cfg).point_features.text is None


def test_the_registry_finds_every_policy_folder():
    """One method a folder of sgr/policies (base.py and spec.py are modules, not policies)."""
    assert set(method_names()) == {
        "sgr",
        "sgrv2",
        "pointnext-lfs",
        "densefusion",
        "sgr-rgb-points",
        "clip-2d",
        "r3m",
        "pointnext-ulip",
        "peract",
    }


def test_an_unknown_method_is_refused_when_built_naming_the_choices():
    cfg = small_cfg()
    cfg.model.set_method("nope", cfg.train.preset)
    with pytest.raises(ValueError, match=r"unknown method 'nope'; choose from \(.*'sgrv2'"):
        build_policy(cfg)


def _run(code: str, **env) -> str:
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    path = os.pathsep.join([str(repo), *([env.pop("extra_path")] if "extra_path" in env else [])])
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": path, **env},
        cwd=repo,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.e2e
def test_a_config_validates_and_methods_list_without_importing_a_model():
    code = (
        "import sys\n"
        "from sgr.config import RunConfig, preset\n"
        "RunConfig.from_dict(preset('cpu').to_dict())\n"
        "from sgr.policies import method_names\n"
        "assert len(method_names()) == 9\n"
        "print(sorted(m for m in sys.modules if '.modeling_' in m or m == 'sgr.policies.base'))\n"
    )
    assert _run(code) == "[]"


TOY_INIT = """from sgr.policies.spec import MethodSpec
from toy_policies.toy.configuration_toy import ToyConfig


def build(conf, inputs):
    from toy_policies.toy import modeling_toy

    return modeling_toy.ToyPolicy(conf, inputs)


METHOD = MethodSpec(
    name="toy", build=build, image_features=False, config=ToyConfig, description="mean point + proprio, linear"
)
"""

TOY_CONFIG = """from dataclasses import dataclass, field

from sgr.config import PolicyConfig
from sgr.nn.config import PointNetConfig


@dataclass
class ToyConfig(PolicyConfig):
    hidden: int = 16
    pointnet: PointNetConfig = field(default_factory=PointNetConfig)  # its sampling plan's stages

    def __post_init__(self):
        if isinstance(self.pointnet, dict):
            self.pointnet = PointNetConfig(**self.pointnet)
        if not isinstance(self.hidden, int) or self.hidden < 1:
            raise ValueError(f"toy.hidden must be an integer >= 1, got {self.hidden!r}")

    def point_net(self):
        return self.pointnet

    def head_sizes(self):
        return (self.hidden,)

    @classmethod
    def preset(cls, name):
        return cls(hidden=4 if name == "smoke" else 16)
"""

TOY_MODEL = """import torch
import torch.nn as nn

from sgr.data import keys
from sgr.policies.base import KeyframePolicy


class ToyPolicy(KeyframePolicy):
    def __init__(self, conf, inputs):
        super().__init__(conf, inputs, feature_dim=conf.hidden)
        self.net = nn.Linear(3 + keys.PROPRIO_DIM, conf.hidden)

    def encode(self, batch):
        p = self.normalize_points(batch[keys.B_POINTS].float()).mean(1)
        z = self.normalize_proprio(batch[keys.B_PROPRIO].float())
        return torch.relu(self.net(torch.cat([p, z], -1)))

    def prepare_observation(self, obs):
        raise NotImplementedError("the toy is trained in a test, never rolled out")
"""


def test_a_new_method_is_one_new_folder(tmp_path, monkeypatch, synth_ds, capsys):
    """A folder with ``METHOD``, its model and its own sized configuration, in a package named by
    ``$SGR_POLICY_PACKAGES`` (here a temporary one; in the library, ``sgr/policies``), is a method
    ``sgr.train`` trains, sizes (``--policy hidden=8``, its preset's 4 without) and loads: no file
    outside the folder is edited."""
    from sgr.checkpoint import checkpoint_paths, load_policy, read_checkpoint
    from sgr.config import preset
    from sgr.train import main

    folder = tmp_path / "toy_policies" / "toy"
    folder.mkdir(parents=True)
    (tmp_path / "toy_policies" / "__init__.py").write_text("")
    (folder / "__init__.py").write_text(TOY_INIT)
    (folder / "configuration_toy.py").write_text(TOY_CONFIG)
    (folder / "modeling_toy.py").write_text(TOY_MODEL)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("SGR_POLICY_PACKAGES", "toy_policies")
    assert "toy" in method_names() and not get_method("toy").image_features
    assert type(preset("smoke", "toy").model.policy).__name__ == "ToyConfig"
    argv = ["--dataset", str(synth_ds), "--method", "toy", "--preset", "smoke", "--points", "128", "--no-progress"]
    for extra, hidden in (([], 4), (["--policy", "hidden=8"], 8)):
        run = tmp_path / f"run{hidden}"
        assert main([*argv, *extra, "--iters", "2", "--save-every", "2", "--out", str(run)]) == 0
        path = checkpoint_paths(run)[-1][1]
        pol = load_policy(path)
        assert type(pol).__name__ == "ToyPolicy" and pol.net.weight.shape == (hidden, 7)
        assert pol.head[0].in_features == hidden  # the shared head takes its sizes from the toy's config
        stored = read_checkpoint(path)["config"]["model"]
        assert stored["policy"]["hidden"] == hidden and "pointnet" not in stored
    capsys.readouterr()
    assert main([*argv, "--policy", "width=8", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "toy's ToyConfig has no field 'width'; its fields: hidden, pointnet" in err
    assert main([*argv, "--policy", "hidden=0", "--out", str(tmp_path / "bad")]) == 2
    assert "toy.hidden must be an integer >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()  # refused before anything is written
    monkeypatch.delenv("SGR_POLICY_PACKAGES")
    assert "toy" not in method_names()


def test_a_policy_folder_that_fails_to_import_is_named_every_time(tmp_path, monkeypatch):
    """Not a registry with the methods that happened to import before it."""
    from sgr import policies as M

    (tmp_path / "broken_policies" / "bad").mkdir(parents=True)
    (tmp_path / "broken_policies" / "__init__.py").write_text("")
    (tmp_path / "broken_policies" / "bad" / "__init__.py").write_text("raise RuntimeError('a missing dependency')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("SGR_POLICY_PACKAGES", "broken_policies")
    for _ in range(2):
        with pytest.raises(M.MethodImportError, match="broken_policies.bad failed to import: RuntimeError: a missing"):
            M.method_names()
    monkeypatch.delenv("SGR_POLICY_PACKAGES")
    assert "sgrv2" in M.method_names()
