"""Fixtures of the SGR tests: small synthetic datasets and small configurations."""

from __future__ import annotations

import os

import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture(autouse=True)
def _few_threads():
    """Keep the tests modest on shared 2-core machines."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def synth_ds(tmp_path_factory):
    """A 10-sample synthetic dataset (four 64x64 cameras)."""
    from sgr.data.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("ds") / "synth", 10, image_size=(64, 64), seed=3)
