"""A synthetic room of known size seen by tilted cameras, reconstructed from the generator's truth.

The room is the project's generator's (`plana3r_core.data.scene.generate_scene`: floor, ceiling, four walls,
doors and windows as recesses).  Each view is ray cast (`data.raycast`) at a small resolution and every pixel
becomes one primitive on the surface it sees: centred at the hit, turned with the surface's normal, and as
large as the pixel's footprint there (its four neighbouring half-pixel rays cut with the hit plane).  The
primitives go through the product's plane merge; the test then labels kinds with its own rule (the room
stage's kinds are built elsewhere) and gives the true gravity.  What the layout measures is compared with the
room's known size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from bench.scenes import to_primitives
from plana3r_core.data.cameras import look_rotation, pose
from plana3r_core.data.raycast import pixel_rays, raycast
from plana3r_core.data.scene import SceneConfig, SceneRects, generate_scene
from plana3r_core.planes.merge import merge_primitives
from plana3r_core.reconstruction import Reconstruction, ViewResult
from plana3r_core.room.frame import Gravity

H, W = 48, 64
HFOV_DEG = 75.0
EMPTY_ROOM = SceneConfig(furniture_count=(0, 0), slanted_prob=0.0, decal_count=(0, 0), opening_prob=1.0)


@dataclass
class SyntheticRoom:
    scene: SceneRects
    recon: Reconstruction
    T_world_from_cam: list[np.ndarray]  # the generator's world (z up, floor z = 0, room centred)
    K: np.ndarray
    gravity: Gravity  # the truth, in camera 1's frame


def room(seed: int = 3) -> SceneRects:
    return generate_scene(np.random.default_rng(seed), EMPTY_ROOM)


def intrinsics(h: int = H, w: int = W) -> np.ndarray:
    f = (w / 2) / math.tan(math.radians(HFOV_DEG) / 2)
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


def tilted(position, yaw_deg: float, pitch_deg: float = -20.0, roll_deg: float = 4.0) -> np.ndarray:
    """A camera at `position` looking along yaw, pitched down and rolled (no camera is held upright)."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    fwd = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    return pose(look_rotation(fwd, math.radians(roll_deg)), np.asarray(position, float))


def ring_cameras(scene: SceneRects, n: int = 8, height: float = 1.5) -> list[np.ndarray]:
    """n cameras near the room's centre looking out all round (every wall and corner seen)."""
    Lx, Ly, _ = scene.room
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        pos = [0.15 * Lx * math.cos(a + math.pi), 0.15 * Ly * math.sin(a + math.pi), height]
        out.append(tilted(pos, math.degrees(a), pitch_deg=-18.0 - 4 * (k % 2), roll_deg=3.0 * (-1) ** k))
    return out


def pair_cameras(scene: SceneRects, baseline_m: float = 0.5) -> list[np.ndarray]:
    """Two cameras at the back of the room looking across it at the far wall (seen end to end)."""
    Lx, Ly, _ = scene.room
    c1 = tilted([-0.25 * baseline_m, -Ly / 2 + 0.4, 1.45], 90.0, pitch_deg=-22.0, roll_deg=3.0)
    c2 = tilted([0.75 * baseline_m, -Ly / 2 + 0.4, 1.45], 86.0, pitch_deg=-19.0, roll_deg=-2.0)
    return [c1, c2]


def _view_primitives(scene: SceneRects, K: np.ndarray, T_wc: np.ndarray, T_1w: np.ndarray, view: int):
    hits = raycast(scene, K, T_wc, H, W)
    ok = (hits.rect >= 0).reshape(-1).numpy()
    z = hits.depth.reshape(-1).numpy().astype(np.float64)
    n_c = hits.normal_cam.reshape(-1, 3).numpy().astype(np.float64)
    rays = pixel_rays(K, H, W).numpy()
    P_c = rays * z[:, None]
    Kinv = np.linalg.inv(K)

    def hit(du: float, dv: float) -> np.ndarray:  # the ray of the pixel offset (du, dv), cut with the plane
        r = rays + (Kinv[:, :2] @ np.array([du, dv]))[None]
        t = (P_c * n_c).sum(1) / (r * n_c).sum(1)
        return r * t[:, None]

    ex = (hit(0.5, 0) - hit(-0.5, 0)) / 2  # half footprint along the pixel's x and y on the plane
    ey = (hit(0, 0.5) - hit(0, -0.5)) / 2
    u = ex / np.linalg.norm(ex, axis=1, keepdims=True)
    v = np.cross(n_c, u)
    # the footprint parallelogram as a rectangle of the same area, along u (edges as long as the footprint)
    rx = np.linalg.norm(ex, axis=1)
    ry = np.abs((np.cross(ex, ey) * n_c).sum(1)) / np.maximum(rx, 1e-12)
    R_c = np.stack([u, v, n_c], 2)  # columns u, v, n
    T_1c = T_1w @ T_wc
    C1 = P_c @ T_1c[:3, :3].T + T_1c[:3, 3]
    R1 = T_1c[:3, :3][None] @ R_c
    rows, cols = np.divmod(np.arange(H * W), W)
    return {
        "centers": C1[ok], "R": R1[ok], "radii": np.stack([rx, ry], 1)[ok], "view": np.full(ok.sum(), view),
        "cell": np.stack([rows, cols], 1)[ok], "level": np.zeros(ok.sum(), np.int64),
    }  # fmt: skip


def label_kinds(recon: Reconstruction, up_cam1: np.ndarray, min_wall_m2: float = 0.3) -> None:
    """The test's own kind rule (the room stage's `kinds` is built elsewhere): against the true up, a plane
    facing up below camera 1 is the floor, facing down the ceiling, a vertical one of some size a wall."""
    for p in recon.planes:
        c = float(np.asarray(p.normal) @ up_cam1)
        below = float(np.asarray(p.centroid) @ up_cam1) < 0
        if c > math.cos(math.radians(15)) and below:
            p.kind = "floor"
        elif c < -math.cos(math.radians(15)) and not below:
            p.kind = "ceiling"
        elif abs(c) < math.sin(math.radians(15)) and p.area_m2 >= min_wall_m2:
            p.kind = "wall"


def reconstruct_room(
    scene: SceneRects, cams: list[np.ndarray], kinds: bool = True, scale: float = 1.0
) -> SyntheticRoom:
    """scale: every length of the reconstruction multiplied by it (a scale error, as the network's)."""
    K = intrinsics()
    T_1w = np.linalg.inv(cams[0])
    parts = [_view_primitives(scene, K, T, T_1w, k) for k, T in enumerate(cams)]
    for part in parts:
        part["centers"] = part["centers"] * scale
        part["radii"] = part["radii"] * scale
    merged = merge_primitives(to_primitives(parts, dtype=torch.float64))
    views = []
    for k, T in enumerate(cams):
        z = np.zeros((H, W), np.float32)
        T_1k = T_1w @ T
        T_1k[:3, 3] *= scale
        views.append(
            ViewResult(index=k, width=W, height=H, K=K, T_1_from_k=T_1k,
                       image=np.zeros((H, W, 3), np.uint8), depth=z, normal=np.zeros((H, W, 3), np.float32),
                       alpha=z, labels=np.zeros((H, W), np.uint16), plane_depth=z,
                       plane_normal=np.zeros((H, W, 3), np.float32))
        )  # fmt: skip
    prims = to_primitives(parts)
    recon = Reconstruction(model="synthetic", views=views, primitives=prims, planes=merged.planes,
                           primitive_plane=merged.primitive_plane,
                           plane_primitives=merged.flattened)  # fmt: skip
    R_1w = T_1w[:3, :3]
    up = R_1w @ np.array([0.0, 0.0, 1.0])
    wall_x = R_1w @ np.array([1.0, 0.0, 0.0])
    gravity = Gravity(up=up, axes=wall_x[None], source="lines", confidence=1.0, n_segments=99,
                      reason="the generator's truth",
                      floor_height_m=float(cams[0][2, 3]) * scale)  # fmt: skip
    recon.gravity = gravity
    if kinds:
        label_kinds(recon, up)
    return SyntheticRoom(scene, recon, cams, K, gravity)


def polygon_room(corners_xy: list[tuple[float, float]], height: float = 2.6) -> SceneRects:
    """A room whose walls follow a convex polygon (counter-clockwise corners, metres): walls at any angle."""
    P = np.asarray(corners_xy, float)
    lo, hi = P.min(0) - 0.5, P.max(0) + 0.5
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    ex, ey, ez = np.eye(3)
    rows = [([mid[0], mid[1], 0.0], ex, ey, half, 1), ([mid[0], mid[1], height], ex, ey, half, 2)]
    for k in range(len(P)):
        a, b = P[k], P[(k + 1) % len(P)]
        d = b - a
        u = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d)
        c = [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, height / 2]
        rows.append((c, u, ez, (np.linalg.norm(d) / 2, height / 2), 3 + k))
    n = len(rows)
    return SceneRects(
        centers=np.array([r[0] for r in rows], float), axis_u=np.array([r[1] for r in rows], float),
        axis_v=np.array([r[2] for r in rows], float), half=np.array([r[3] for r in rows], float),
        plane_id=np.array([r[4] for r in rows], np.int64), material=np.zeros((n, 12)),
        layer=np.zeros(n, np.int64), lights=np.zeros((1, 4)), ambient=0.5,
        noise=np.zeros((1, 4, 4), np.float32),
        room=(float(hi[0] - lo[0]), float(hi[1] - lo[1]), height),
    )  # fmt: skip


def centred_ring(centre_xy, n: int = 8, radius: float = 0.3, height: float = 1.5) -> list[np.ndarray]:
    """n tilted cameras around a point looking out all round."""
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        pos = [centre_xy[0] - radius * math.cos(a), centre_xy[1] - radius * math.sin(a), height]
        out.append(tilted(pos, math.degrees(a), pitch_deg=-18.0 - 4 * (k % 2), roll_deg=3.0 * (-1) ** k))
    return out


def door_jambs(scene: SceneRects, T_wc: np.ndarray, K: np.ndarray, h: int = H, w: int = W):
    """A door seen by the camera: its two jambs' edges on the wall face at 1 m height (world), their pixels
    and the door's true width; None when the camera sees no whole door."""
    U, V, C, half = scene.axis_u, scene.axis_v, scene.centers, scene.half
    jambs = [i for i in range(len(C)) if abs(V[i][2]) > 0.99 and abs(U[i][2]) < 0.01
             and abs(C[i][2] - half[i][1]) < 1e-6 and half[i][0] < 0.2]  # fmt: skip
    T_cw = np.linalg.inv(T_wc)
    for a in jambs:
        for b in jambs:
            if b <= a or abs(U[a] @ U[b]) < 0.99 or abs(half[a][0] - half[b][0]) > 1e-9:
                continue
            ea, eb = C[a] + U[a] * half[a][0], C[b] + U[b] * half[b][0]
            if abs((ea - eb) @ U[a]) > 0.02:
                ea, eb = C[a] - U[a] * half[a][0], C[b] - U[b] * half[b][0]
            width = float(np.linalg.norm((ea - eb)[:2]))
            if not 0.7 < width < 1.1:
                continue
            pts = [np.array([e[0], e[1], 1.0]) for e in (ea, eb)]
            px = []
            for X in pts:
                Xc = T_cw[:3, :3] @ X + T_cw[:3, 3]
                u = K @ Xc
                if Xc[2] > 0.3 and 1 <= u[0] / u[2] < w - 1 and 1 <= u[1] / u[2] < h - 1:
                    px.append(u[:2] / u[2])
            if len(px) == 2:
                return pts, px, width
    return None
