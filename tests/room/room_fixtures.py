"""A synthetic room seen by a tilted camera, as noisy primitives with a known truth (tests/room).

World frame: z up, the floor at z = 0 (as `data.scene`).  Each world rectangle is tiled into cells of about
`cell` metres, moved into the camera frame (OpenCV) and perturbed as a network's primitives would be (normal
tilts, offsets along the normal); every primitive keeps the index of the rectangle it came from, so a test
knows each primitive's true plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from bench.scenes import perturb
from plana3r_core.geometry import rotmat_to_quat
from plana3r_core.primitives import Primitives
from plana3r_core.reconstruction import Reconstruction, ViewResult
from plana3r_core.room.frame import Gravity

EX, EY, EZ = np.eye(3)
H, W = 48, 64
K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])


@dataclass(frozen=True)
class Rect:
    """A world rectangle: centre, unit in-plane axes u, v, half-extents; `kind` is the truth."""

    center: tuple[float, float, float]
    u: tuple[float, float, float]
    v: tuple[float, float, float]
    hu: float
    hv: float
    kind: str  # floor | ceiling | wall | other


def camera(pitch_deg: float, roll_deg: float, yaw_deg: float = 0.0) -> np.ndarray:
    """R_cam_from_world of a camera looking along world +y (yawed), pitched down by `pitch_deg` and rolled."""
    # camera axes in the world: x right, y down, z forward (an upright camera looking along +y)
    R = np.stack([EX, -EZ, EY])  # rows: camera axes in world coordinates
    p, r, y = np.radians([pitch_deg, roll_deg, yaw_deg])
    pitch = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])  # about camera x
    roll = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])  # about camera z
    yaw = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])  # about world z
    return roll @ pitch @ R @ yaw.T


def room(table: bool = True, slanted: bool = True) -> list[Rect]:
    """A 4 x 5 m room, 2.6 m high, seen from (0, 0, 1.5): floor, ceiling, three walls, a table top 0.75 m
    high, a board leaning 45° on the back wall."""
    rects = [
        Rect((0, 2.5, 0), EX, EY, 2.0, 2.5, "floor"),
        Rect((0, 2.5, 2.6), EX, EY, 2.0, 2.5, "ceiling"),
        Rect((-2.0, 2.5, 1.3), EY, EZ, 2.5, 1.3, "wall"),
        Rect((2.0, 2.5, 1.3), EY, EZ, 2.5, 1.3, "wall"),
        Rect((0, 5.0, 1.3), EX, EZ, 2.0, 1.3, "wall"),
    ]
    if table:
        rects.append(Rect((0.6, 2.2, 0.75), EX, EY, 0.6, 0.45, "other"))
    if slanted:
        t = np.radians(45)
        v = np.array([0.0, np.sin(t), np.cos(t)])  # leaning back onto the wall at y = 5
        rects.append(Rect(tuple(np.array([-1.0, 4.6, 0.6])), EX, tuple(v), 0.4, 0.6, "other"))
    return rects


@dataclass
class Scene:
    prims: Primitives  # camera frame
    source: np.ndarray  # [P] index of each primitive's rectangle
    rects: list[Rect]
    R: np.ndarray  # R_cam_from_world
    C: np.ndarray  # camera centre (world)

    def to_camera(self, d: np.ndarray) -> np.ndarray:
        return self.R @ np.asarray(d, np.float64)

    @property
    def up(self) -> np.ndarray:
        return self.to_camera(EZ)

    def gravity(self, axes: bool = True) -> Gravity:
        ax = np.stack([self.to_camera(EX), self.to_camera(EY)]) if axes else np.zeros((0, 3))
        return Gravity(up=self.up, axes=ax, source="lines", confidence=1.0, n_segments=100, reason="truth")

    def true_normal(self, r: int) -> np.ndarray:
        """Rectangle r's normal in the camera frame, facing the camera."""
        rc = self.rects[r]
        n = np.cross(rc.u, rc.v)
        n = n if n @ (self.C - np.asarray(rc.center)) > 0 else -n
        return self.to_camera(n)


def scene(pitch_deg=25.0, roll_deg=8.0, yaw_deg=10.0, *, rects=None, cell=0.25, tilt_deg=6.0, offset_m=0.01,
          bias_deg=8.0, seed=0) -> Scene:  # fmt: skip
    """The room's rectangles as primitives of the camera: random normal tilts (`tilt_deg`, std) and offsets,
    and one systematic turn of every normal by `bias_deg` about a fixed axis (a network's normals on real
    photos are off together, not only at random); centres on the true planes up to the offsets."""
    rects = room() if rects is None else rects
    R = camera(pitch_deg, roll_deg, yaw_deg)
    C = np.array([0.0, 0.0, 1.5])
    rng = np.random.default_rng(seed)
    axis = np.array([1.0, 1.0, 0.3]) / np.linalg.norm([1.0, 1.0, 0.3])
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    b_ = np.radians(bias_deg)
    bias = np.eye(3) + np.sin(b_) * Kx + (1 - np.cos(b_)) * Kx @ Kx
    parts, source = [], []
    for k, rc in enumerate(rects):
        u, v = np.asarray(rc.u, float), np.asarray(rc.v, float)
        n = np.cross(u, v)
        if n @ (C - np.asarray(rc.center)) < 0:  # face the camera
            v = -v
        nu, nv = max(1, round(2 * rc.hu / cell)), max(1, round(2 * rc.hv / cell))
        gu = (np.arange(nu) + 0.5) / nu * 2 * rc.hu - rc.hu
        gv = (np.arange(nv) + 0.5) / nv * 2 * rc.hv - rc.hv
        a, b = np.meshgrid(gu, gv)
        X = np.asarray(rc.center) + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
        m = len(X)
        Rw = np.stack([u, v, np.cross(u, v)], 1)
        part = {
            "centers": (X - C) @ R.T, "R": np.repeat((bias @ R @ Rw)[None], m, 0),
            "radii": np.tile([rc.hu / nu, rc.hv / nv], (m, 1)), "view": np.zeros(m, np.int64),
            "cell": np.stack([np.full(m, k), np.arange(m)], 1), "level": np.zeros(m, np.int64),
        }  # fmt: skip
        perturb(part, rng, offset_m, tilt_deg)
        parts.append(part)
        source.append(np.full(m, k))
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    prims = Primitives(
        centers=torch.as_tensor(cat["centers"], dtype=torch.float32),
        quats=rotmat_to_quat(torch.as_tensor(cat["R"], dtype=torch.float64)).float(),
        radii=torch.as_tensor(cat["radii"], dtype=torch.float32),
        view=torch.as_tensor(cat["view"]),
        cell=torch.as_tensor(cat["cell"]),
        level=torch.as_tensor(cat["level"]),
    )
    return Scene(prims, np.concatenate(source), rects, R, C)


def reconstruction(prims: Primitives, gravity: Gravity | None) -> Reconstruction:
    z = np.zeros((H, W), np.float32)
    image = np.zeros((H, W, 3), np.uint8)
    view = ViewResult(index=0, width=W, height=H, K=K, T_1_from_k=np.eye(4), image=image, depth=z,
                      normal=np.zeros((H, W, 3), np.float32), alpha=z)  # fmt: skip
    rec = Reconstruction(model="synthetic", views=[view], primitives=prims)
    rec.gravity = gravity
    return rec
