"""Shared test fixtures.  Real data comes from the small fixture in tests/data/real (see its SOURCE.md);
the tests never read outside the repository (.ci/run checks it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Spin-waiting OpenMP threads collapse on a shared 2-core machine (docs/benchmarks.md); set before torch.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = REPO / "tests" / "data" / "real"


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    """The real-data fixture root: the layout of the full evaluation sets, a few frames per source."""
    return REAL_DATA


@pytest.fixture(scope="session")
def real_pair_dir(real_data_dir: Path) -> Path:
    """One real two-frame indoor pair (TUM RGB-D via DeMoN), with depth, K and poses in scene.json."""
    return real_data_dir / "demon_tum_rgbd" / "pair_00001"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    import torch

    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="no CUDA device on this machine")
    for item in items:
        if "cuda" in item.keywords:
            item.add_marker(skip)
