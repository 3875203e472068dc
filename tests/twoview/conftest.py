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


def _views(seed: int, n: int) -> dict:
    """n views of one synthetic room: generate_pair's first and second camera and n - 2 cameras between them
    (rotation slerped, centre interpolated), all with the first view's K."""
    from scipy.spatial.transform import Rotation, Slerp

    from plana3r_core.data.cameras import intrinsics, sample_first, sample_second
    from plana3r_core.data.scene import generate_scene
    from plana3r_core.data.synthetic import _usable, render_view

    cfg = SyntheticConfig(camera=CameraConfig(width=320, height=240))
    rng = np.random.Generator(np.random.PCG64(seed))
    H, W = cfg.camera.height, cfg.camera.width
    for _ in range(20):
        scene = generate_scene(rng, cfg.scene)
        T1 = sample_first(scene, rng, cfg.camera)
        if T1 is None:
            continue
        K = intrinsics(rng, cfg.camera)
        v1 = render_view(scene, K, T1, H, W, rng)
        if not _usable(v1["depth"], cfg):
            continue
        centre = v1["depth"][H // 2, W // 2].item()
        ray = np.linalg.inv(K) @ np.array([(W - 1) / 2, (H - 1) / 2, 1.0])
        T2 = sample_second(scene, T1, T1[:3, :3] @ (ray * centre) + T1[:3, 3], rng, cfg.camera)
        if T2 is not None:
            break
    else:
        raise RuntimeError(f"no usable room for seed {seed}")
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T1[:3, :3], T2[:3, :3]])))
    poses, images = [], []
    for f in np.linspace(0.0, 1.0, n):
        T = np.eye(4)
        T[:3, :3] = slerp([f]).as_matrix()[0]
        T[:3, 3] = (1 - f) * T1[:3, 3] + f * T2[:3, 3]
        v = render_view(scene, K, T, H, W, rng)
        images.append((v["rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        poses.append(T)
    return {
        "images": images,
        "K": [K.astype(np.float64)] * n,
        "T_1_from": [np.linalg.inv(poses[0]) @ T for T in poses],
    }


@pytest.fixture(scope="session")
def synthetic_views() -> dict:
    """Four views of one room (known poses) for the N-view tests."""
    return _views(SEEDS[0], 4)


HINT_ROOM_SEED = HELDOUT_SEED_BASE + 104  # textured enough for SIFT at 320x240


@pytest.fixture(scope="session")
def hint_room() -> dict:
    """The synthetic room of test_scale_hint.py and test_scale_lengths.py, with its truth."""
    p = generate_pair(HINT_ROOM_SEED, SyntheticConfig(camera=CameraConfig(width=320, height=240)))
    return {
        "images": [(p["rgb"][v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for v in range(2)],
        "K": [p["K"][v].double().numpy() for v in range(2)],
        "depth": [p["depth"][v].numpy().astype(np.float64) for v in range(2)],
        "normal": [p["normal"][v].permute(1, 2, 0).numpy().astype(np.float64) for v in range(2)],
        "plane_id": [p["plane_id"][v].numpy() for v in range(2)],
        "T_world_from_cam": [p["T_world_from_cam"][v].double().numpy() for v in range(2)],
        "T_1_from_2": p["T_1_from_2"].double().numpy(),
    }
