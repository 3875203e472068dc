"""Shared test fixtures.  Real data is read from ../shared (never copied into the repository)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Spin-waiting OpenMP threads collapse on a shared 2-core machine (docs/benchmarks.md); set before torch.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("PLANA3R_SHARED", REPO.parent / "shared"))
REAL_DATA = SHARED / "data" / "real"


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    if not REAL_DATA.is_dir():
        pytest.fail(f"real data folder missing: {REAL_DATA} (set PLANA3R_SHARED)")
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
