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
