"""The method registry: every registered method is its own network."""

import pytest
from sgr_testutils import small_cfg

from sgr.methods import build_policy, get_method, method_names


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
        cfg.model.method = m
        cfg.model.language = language
        sigs[m] = _signature(build_policy(cfg))
    seen = {}
    for m, s in sigs.items():
        assert s not in seen, f"{m} builds the same network as {seen.get(s)}"
        seen[s] = m


def test_sgr_is_the_papers_sgr_without_colour_in_the_points():
    cfg = small_cfg()
    cfg.model.method = "sgr"
    pol = build_policy(cfg)
    assert pol.point_features.rgb is None
    cfg.model.method = "sgr-rgb-points"
    assert build_policy(cfg).point_features.rgb is not None


def test_language_reaches_the_points_of_pointnext_lfs():
    cfg = small_cfg()
    cfg.model.method = "pointnext-lfs"
    cfg.model.language = True
    assert build_policy(cfg).point_features.text is not None
    cfg.model.language = False
    assert build_policy(cfg).point_features.text is None


def test_the_registry_finds_every_method_file():
    """The paper's two beside their policies, one per module of sgr/baselines (common.py registers none)."""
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
    cfg.model.method = "nope"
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
def test_a_config_validates_without_importing_a_model():
    code = (
        "import sys\n"
        "from sgr.config import RunConfig, preset\n"
        "RunConfig.from_dict(preset('cpu').to_dict())\n"
        "print(sorted(m for m in sys.modules if m in ('sgr.methods', 'sgr.policy', 'sgr.locality')"
        " or m.startswith('sgr.baselines')))\n"
    )
    assert _run(code) == "[]"


@pytest.mark.e2e
def test_a_new_method_is_one_new_file(tmp_path):
    """A module with a decorated builder, in a discovered package, is a method (here the package is
    a temporary one added to the discovered packages; in the library it is sgr/baselines)."""
    pkg = tmp_path / "more_methods"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "geometry_only.py").write_text(
        "from sgr.methods import register_method\n"
        "from sgr.policy import SGRPolicy\n\n"
        "@register_method('geometry-only', image_features=False, description='PointNeXt alone')\n"
        "def build(cfg):\n"
        "    return SGRPolicy(cfg, semantic=False)\n"
    )
    code = (
        "import sgr.methods as M\n"
        "M.METHOD_PACKAGES = (*M.METHOD_PACKAGES, 'more_methods')\n"
        "import sys; sys.path.insert(0, 'tests/sgr')\n"
        "from sgr_testutils import small_cfg\n"
        "cfg = small_cfg(); cfg.model.method = 'geometry-only'\n"
        "spec = M.get_method('geometry-only')\n"
        "print(spec.image_features, spec.points, type(M.build_policy(cfg)).__name__, len(M.method_names()))\n"
    )
    assert _run(code, extra_path=str(tmp_path)) == "False True SGRPolicy 10"


def test_a_method_module_that_fails_to_import_is_named_every_time(tmp_path, monkeypatch):
    """Not a registry with the methods that happened to import before it."""
    from sgr import methods as M

    pkg = tmp_path / "broken_methods"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "bad.py").write_text("raise RuntimeError('a missing dependency')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(M, "METHOD_PACKAGES", (*M.METHOD_PACKAGES, "broken_methods"))
    monkeypatch.setattr(M, "_DISCOVERED", False)
    for _ in range(2):
        with pytest.raises(M.MethodImportError, match="broken_methods.bad failed to import: RuntimeError: a missing"):
            M.method_names()
