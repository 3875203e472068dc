"""Synthetic pairs from the project's data generator (known pose, depth and normals; no external data)."""

from __future__ import annotations

import numpy as np
import pytest

from plana3r_core.data.cameras import CameraConfig
from plana3r_core.data.synthetic import HELDOUT_SEED_BASE, SyntheticConfig, generate_pair

# two held-out seeds whose rooms are textured enough for SIFT at 320x240 (good overlap)
SEEDS = (HELDOUT_SEED_BASE + 104, HELDOUT_SEED_BASE + 106)


def _pair(seed: int) -> dict:
    p = generate_pair(seed, SyntheticConfig(camera=CameraConfig(width=320, height=240)))
    return {
        "images": [(p["rgb"][v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for v in range(2)],
        "K": [p["K"][v].double().numpy() for v in range(2)],
        "depth": [p["depth"][v].numpy().astype(np.float64) for v in range(2)],
        "normal": [p["normal"][v].permute(1, 2, 0).numpy().astype(np.float64) for v in range(2)],
        "T_1_from_2": p["T_1_from_2"].double().numpy(),
    }


@pytest.fixture(scope="session")
def synthetic_pairs() -> list[dict]:
    return [_pair(s) for s in SEEDS]
