"""Synthetic primitive sets with a known plane structure (for the planes benchmark and tests).

A plane patch is tiled into a regular grid of rectangles whose normals face camera 1 (at the origin,
OpenCV axes: x right, y down, z forward).  Optional noise perturbs centres along the normal and tilts
normals, as a model's predictions would be.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from plana3r_core.geometry import rotmat_to_quat
from plana3r_core.primitives import Primitives


@dataclass(frozen=True)
class Patch:
    """A rectangle of a plane: centre, in-plane axes u, v (normal = u × v), full width/height in metres."""

    center: tuple[float, float, float]
    u: tuple[float, float, float]
    v: tuple[float, float, float]
    width: float
    height: float


# A corner of a room seen by camera 1: floor (1.2 m below the camera), left wall, back wall.
ROOM = (
    Patch(center=(0.0, 1.2, 3.5), u=(1, 0, 0), v=(0, 0, 1), width=4.0, height=3.0),  # floor, normal -y
    Patch(center=(-2.0, 0.0, 3.5), u=(0, 0, 1), v=(0, -1, 0), width=3.0, height=2.4),  # left wall, +x
    Patch(center=(0.0, 0.0, 5.0), u=(1, 0, 0), v=(0, -1, 0), width=4.0, height=2.4),  # back wall, -z
)


def tile_patch(
    patch: Patch, nx: int, ny: int, *, view: int = 0, overlap: float = 1.0, level: int = 0, cell0: int = 0
) -> dict[str, np.ndarray]:
    """Split a patch into nx × ny rectangles (radii scaled by `overlap`; 1 = edge to edge)."""
    u, v = np.asarray(patch.u, float), np.asarray(patch.v, float)
    n = np.cross(u, v)
    R = np.stack([u, v, n], 1)
    if np.linalg.det(R) < 0.5:
        raise ValueError("patch axes must be orthonormal")
    sx, sy = patch.width / nx, patch.height / ny
    gx, gy = np.meshgrid(
        (np.arange(nx) + 0.5) * sx - patch.width / 2, (np.arange(ny) + 0.5) * sy - patch.height / 2
    )
    centers = np.asarray(patch.center, float) + gx.reshape(-1, 1) * u + gy.reshape(-1, 1) * v
    m = nx * ny
    rows, cols = np.divmod(np.arange(m), nx)
    return {
        "centers": centers,
        "R": np.repeat(R[None], m, 0),
        "radii": np.tile([sx / 2 * overlap, sy / 2 * overlap], (m, 1)),
        "view": np.full(m, view),
        "cell": np.stack([rows + cell0, cols], 1),
        "level": np.full(m, level),
    }


def perturb(parts: dict[str, np.ndarray], rng: np.random.Generator, offset_m: float, tilt_deg: float) -> None:
    """Add Gaussian noise along the normal (offset_m) and a random tilt (tilt_deg, std) in place."""
    m = len(parts["centers"])
    R = parts["R"]
    parts["centers"] = parts["centers"] + rng.normal(0, offset_m, (m, 1)) * R[:, :, 2]
    axis = rng.normal(size=(m, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.deg2rad(rng.normal(0, tilt_deg, m))
    K = np.zeros((m, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K = K - K.transpose(0, 2, 1)
    s, c = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
    dR = np.eye(3)[None] + s * K + (1 - c) * (K @ K)
    parts["R"] = dR @ R


def to_primitives(parts: list[dict[str, np.ndarray]], dtype: torch.dtype = torch.float32) -> Primitives:
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return Primitives(
        centers=torch.as_tensor(cat["centers"], dtype=dtype),
        quats=rotmat_to_quat(torch.as_tensor(cat["R"], dtype=torch.float64)).to(dtype),
        radii=torch.as_tensor(cat["radii"], dtype=dtype),
        view=torch.as_tensor(cat["view"], dtype=torch.long),
        cell=torch.as_tensor(cat["cell"], dtype=torch.long),
        level=torch.as_tensor(cat["level"], dtype=torch.long),
    )


def room_scene(
    n_per_patch: tuple[int, int] = (8, 6), *, views: int = 1, seed: int = 0, offset_m: float = 0.0,
    tilt_deg: float = 0.0, patches: tuple[Patch, ...] = ROOM,
) -> Primitives:  # fmt: skip
    """The ROOM patches tiled n_per_patch each, once per view (views overlap exactly, as duplicates would)."""
    rng = np.random.default_rng(seed)
    parts = []
    for view in range(views):
        for k, patch in enumerate(patches):
            p = tile_patch(patch, *n_per_patch, view=view, cell0=k * n_per_patch[1])
            if offset_m or tilt_deg:
                perturb(p, rng, offset_m, tilt_deg)
            parts.append(p)
    return to_primitives(parts)


def large_scene(target: int = 6000, seed: int = 0) -> Primitives:
    """About `target` noisy primitives: the room corner plus box furniture, two views (for the benchmark)."""
    boxes = []
    rng = np.random.default_rng(seed)
    for _ in range(6):
        x, z = rng.uniform(-1.4, 1.4), rng.uniform(2.5, 4.5)
        h, w = rng.uniform(0.3, 0.8), rng.uniform(0.4, 0.8)
        boxes.append(Patch(center=(x, 1.2 - h, z), u=(1, 0, 0), v=(0, 0, 1), width=w, height=w))  # top
        front = Patch(center=(x, 1.2 - h / 2, z - w / 2), u=(1, 0, 0), v=(0, -1, 0), width=w, height=h)
        boxes.append(front)
    patches = ROOM + tuple(boxes)
    per = max(2, int(round(np.sqrt(target / (2 * len(patches))))))
    return room_scene((per, per), views=2, seed=seed, offset_m=0.01, tilt_deg=2.0, patches=patches)
