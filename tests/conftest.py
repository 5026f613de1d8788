"""Shared pytest setup: offline hub, few threads, fixed seeds."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def real_reach_ds(tmp_path_factory):
    """Eight rendered ReachShape decisions (motion-planned demos, decision states only, 64 px cameras)."""
    from demos.build_dataset import BuildConfig, build
    from demos.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("real")
    generate(GenerateConfig("ReachShape-v1", num=8, seed_start=500), root / "demos", progress=False)
    out = root / "ReachShape-v1"
    build(
        BuildConfig(str(root / "demos" / "ReachShape-v1"), str(out), every_n=0, camera_size=64),
        progress=False,
    )
    return out
