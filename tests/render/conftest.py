"""Renderer test fixtures: both CPU backends, a shared per-session extension cache."""

from __future__ import annotations

import pytest


@pytest.fixture(params=["reference", "compiled"])
def backend(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="session")
def compiled() -> None:
    """Build/load the native extension once (a build failure fails the test loudly)."""
    from plana3r_ext.loader import load

    load()
