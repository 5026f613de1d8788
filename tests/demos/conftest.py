import pytest

from demos.generate import GenerateConfig, generate


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory):
    """Two real demos each of ReachShape and SlideBlockToColorTarget (state-only)."""
    root = tmp_path_factory.mktemp("demos")
    for env_id in ("ReachShape-v1", "SlideBlockToColorTarget-v1"):
        generate(GenerateConfig(env_id, num=2, seed_start=100), root, progress=False)
    return root
