"""Fixtures of the plane-stage tests."""

from __future__ import annotations

import pytest
from planes_fixtures import room_reconstruction

from plana3r_core.options import ReconstructOptions
from plana3r_core.planes.stage import build_planes
from plana3r_core.reconstruction import Reconstruction


@pytest.fixture(scope="module")
def planes_run() -> tuple[Reconstruction, list[tuple[str, float]]]:
    """The room corner through build_planes (reference renderer), with the progress calls it made."""
    recon = room_reconstruction()
    stages: list[tuple[str, float]] = []
    build_planes(
        recon, ReconstructOptions(min_mask_px=100), lambda s, f: stages.append((s, f)), backend="reference"
    )
    return recon, stages


@pytest.fixture(scope="module")
def planes_recon(planes_run: tuple[Reconstruction, list]) -> Reconstruction:
    return planes_run[0]
