"""Helpers of the plane-stage tests: a synthetic two-view reconstruction of a room corner."""

from __future__ import annotations

import numpy as np

from bench import scenes
from plana3r_core.reconstruction import Reconstruction, ViewResult

H, W = 96, 128
K = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])


def make_view(
    index: int, T_1_from_k: np.ndarray, height: int = H, width: int = W, K_: np.ndarray = K
) -> ViewResult:
    rng = np.random.default_rng(index)
    z = np.zeros((height, width), np.float32)
    return ViewResult(
        index=index,
        width=width,
        height=height,
        K=K_,
        T_1_from_k=T_1_from_k,
        image=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
        depth=z,
        normal=np.zeros((height, width, 3), np.float32),
        alpha=z,
        num_primitives=48 * 3,
    )


def second_pose() -> np.ndarray:
    """Camera 2: 30 cm to the right, turned 5° about y."""
    a = np.deg2rad(5)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [0.3, 0.0, 0.0]
    return T


def room_reconstruction() -> Reconstruction:
    prims = scenes.room_scene((8, 6), views=2, offset_m=0.01, tilt_deg=2.0, seed=0)
    return Reconstruction(
        model="synthetic", views=[make_view(0, np.eye(4)), make_view(1, second_pose())], primitives=prims
    )
