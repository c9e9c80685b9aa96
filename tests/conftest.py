"""Shared fixtures: the third-party data folder beside the project (../shared/data)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
# A tiny EndoVO (seconds per epoch on the smoke profile) for tests of the training machinery, not of learning.
TINY_NETWORK = [
    "model.lstm_hidden=32",
    "model.stem_channels=[8,16]",
    "model.inception_widths=[[8,8,8,4,4,4],[8,8,8,4,4,4],[8,8,8,4,4,4]]",
]


@pytest.fixture
def shared_data() -> Path:
    """../shared/data relative to the project root; tests using it skip when it is absent (a user's clone)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"third-party test data not found at {SHARED_DATA} (only present on the project machines)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def smoke_cfg():
    """The real `generate` config composed with the smoke profile (cameras, domains, trajectory classes)."""
    from bench.config import compose_config

    return compose_config("generate", ["profile=smoke"])


@pytest.fixture(scope="session")
def data_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke profile's datasets, generated once per test session (training tests only read them)."""
    from bench.config import compose_config
    from bench.generate import run as generate

    root = tmp_path_factory.mktemp("smoke-data")
    generate(compose_config("generate", ["profile=smoke", f"data_root={root}", "progress=false"]))
    return root
