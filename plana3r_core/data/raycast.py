"""Exact ray casting of rectangle scenes: per pixel the nearest rectangle hit along the pixel's ray
(and the nearest of the scene's curved clutter, `clutter.py`: spheres, upright cylinders and their caps).

Pixel (u, v) is evaluated at its integer coordinates (ARCHITECTURE §3), so the ray of pixel (u, v) is
K⁻¹·(u, v, 1) with z = 1 and the ray parameter at the hit is directly the camera z-depth.
Decals (layer 1) win ties against the coplanar surface they lie on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from plana3r_core.data.scene import KIND_CAP, KIND_CYLINDER, KIND_SPHERE, SceneRects

_DECAL_BIAS = 1e-4  # metres; ordering bias only, the returned depth is exact
_CHUNK = 12288  # pixels per chunk (bounds the [pixels x rects] temporaries)


@dataclass
class RayHits:
    """Per-pixel hits, shapes [H, W, ...].  rect = -1 and depth = 0 where nothing is hit."""

    depth: Tensor  # [H, W] float32 camera z (metres)
    rect: Tensor  # [H, W] int64 surface index: a rectangle (< R), or R + q for clutter surface q
    normal_cam: Tensor  # [H, W, 3] float32 unit normal in the camera frame, facing the camera
    local: Tensor  # [H, W, 2] float32 surface coordinates (metres): a rectangle's u, v; clutter: around, up
    point_world: Tensor  # [H, W, 3] float32


def pixel_rays(K: np.ndarray, H: int, W: int) -> Tensor:
    """[H*W, 3] unit-z rays (camera frame) of the integer pixel grid, row-major."""
    Kt = torch.as_tensor(K, dtype=torch.float64)
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    x = (u - Kt[0, 2] - Kt[0, 1] * (v - Kt[1, 2]) / Kt[1, 1]) / Kt[0, 0]
    y = (v - Kt[1, 2]) / Kt[1, 1]
    return torch.stack([x, y, torch.ones_like(x)], -1).reshape(-1, 3)


def raycast(
    scene: SceneRects, K: np.ndarray, T_world_from_cam: np.ndarray, H: int, W: int, near: float = 1e-3
) -> RayHits:
    """Cast the H×W pixel rays of a pinhole camera into the scene."""
    T = np.asarray(T_world_from_cam, float)
    R_cw = T[:3, :3].T
    t_cw = -R_cw @ T[:3, 3]
    c = torch.as_tensor(scene.centers @ R_cw.T + t_cw)  # [R, 3] camera frame
    au = torch.as_tensor(scene.axis_u @ R_cw.T)
    av = torch.as_tensor(scene.axis_v @ R_cw.T)
    half = torch.as_tensor(scene.half)
    keep = _in_frustum(c, au, av, half, K, H, W, near)
    ids = torch.nonzero(keep)[:, 0]
    c, au, av, half = c[ids].float(), au[ids].float(), av[ids].float(), half[ids].float()
    n = torch.linalg.cross(au, av)
    bias = torch.as_tensor(scene.layer)[ids].float() * _DECAL_BIAS
    n_dot_c = (n * c).sum(-1)
    u_dot_c = (au * c).sum(-1)
    v_dot_c = (av * c).sum(-1)
    rays = pixel_rays(K, H, W).float()
    N = rays.shape[0]
    depth = torch.zeros(N)
    rect = torch.full((N,), -1, dtype=torch.long)
    cl = _clutter_in_camera(scene, R_cw, t_cw)
    cl_hit = torch.full((N,), -1, dtype=torch.long)  # clutter surface index per pixel, -1 = a rectangle won
    for s in range(0, N, _CHUNK):
        d = rays[s : s + _CHUNK]
        denom = d @ n.T  # [n, R]
        ok = denom.abs() > 1e-12
        t = torch.where(ok, n_dot_c / torch.where(ok, denom, torch.ones_like(denom)), torch.zeros_like(denom))
        su = t * (d @ au.T) - u_dot_c
        sv = t * (d @ av.T) - v_dot_c
        hit = ok & (t > near) & (su.abs() <= half[:, 0]) & (sv.abs() <= half[:, 1])
        key = torch.where(hit, t - bias, torch.full_like(t, float("inf")))
        best_key, best = key.min(-1)
        found = torch.isfinite(best_key)
        t_best = torch.where(found, t.gather(1, best[:, None])[:, 0], torch.zeros(()))
        depth[s : s + _CHUNK] = t_best
        rect[s : s + _CHUNK] = torch.where(found, best, torch.full_like(best, -1))
        if cl is not None:
            tq, q = _clutter_t(cl, d, near).min(-1)
            wins = torch.isfinite(tq) & (~found | (tq < t_best))
            depth[s : s + _CHUNK] = torch.where(wins, tq, depth[s : s + _CHUNK])
            cl_hit[s : s + _CHUNK] = torch.where(wins, q, torch.full_like(q, -1))
    on_clutter = cl_hit >= 0
    valid = (rect >= 0) | on_clutter
    idx = rect.clamp_min(0)
    rect = torch.where(rect >= 0, ids[idx] if len(ids) else rect, rect)
    X = rays * depth[:, None]
    nc = n[idx] if len(ids) else torch.zeros_like(rays)
    local = (
        torch.stack([(X * au[idx]).sum(-1) - u_dot_c[idx], (X * av[idx]).sum(-1) - v_dot_c[idx]], -1)
        if len(ids)
        else torch.zeros_like(rays[:, :2])
    )
    if cl is not None and bool(on_clutter.any()):
        m = on_clutter
        cn, cu = _clutter_surface(cl, cl_hit[m], X[m])
        nc = nc.clone()
        nc[m], local[m] = cn, cu
        rect = torch.where(m, len(scene) + cl_hit, rect)
    nc = torch.where((nc * rays).sum(-1, keepdim=True) > 0, -nc, nc)  # face the camera
    Xw = X @ torch.as_tensor(T[:3, :3]).float().T + torch.as_tensor(T[:3, 3]).float()
    zero = ~valid[:, None]
    return RayHits(
        depth=depth.reshape(H, W),
        rect=rect.reshape(H, W),
        normal_cam=nc.masked_fill(zero, 0).reshape(H, W, 3).float(),
        local=local.masked_fill(zero, 0).reshape(H, W, 2).float(),
        point_world=Xw.masked_fill(zero, 0).reshape(H, W, 3).float(),
    )


@dataclass
class _CameraClutter:
    kind: Tensor  # [Q]
    center: Tensor  # [Q, 3] camera frame
    radius: Tensor  # [Q]
    height: Tensor  # [Q]
    up: Tensor  # [3] the world's +z in the camera frame
    R_cw: Tensor  # [3, 3] camera from world (rows: world axes in camera coordinates), for surface coordinates


def _clutter_in_camera(scene: SceneRects, R_cw: np.ndarray, t_cw: np.ndarray) -> _CameraClutter | None:
    c = scene.clutter
    if c is None or not len(c):
        return None
    return _CameraClutter(
        kind=torch.as_tensor(c.kind),
        center=torch.as_tensor(c.center @ R_cw.T + t_cw).float(),
        radius=torch.as_tensor(c.radius).float(),
        height=torch.as_tensor(c.height).float(),
        up=torch.as_tensor(R_cw[:, 2]).float(),
        R_cw=torch.as_tensor(R_cw).float(),
    )


def _clutter_t(cl: _CameraClutter, d: Tensor, near: float) -> Tensor:
    """[n, Q] ray parameter (= camera z for unit-z rays d [n, 3]) of the first hit of each clutter surface in
    front of `near`, +inf where the ray misses it."""
    inf = torch.full((d.shape[0], len(cl.kind)), float("inf"))
    e = cl.up
    de = d @ e  # [n]
    ce = cl.center @ e  # [Q]
    # spheres: |t d - c|^2 = r^2
    a = (d * d).sum(-1, keepdim=True)  # [n, 1]
    b = d @ cl.center.T  # [n, Q]
    cc = (cl.center * cl.center).sum(-1) - cl.radius**2
    disc = b * b - a * cc
    t_sph = (b - disc.clamp_min(0).sqrt()) / a
    sph = (disc >= 0) & (t_sph > near)
    # cylinder sides (axis e through the base centre): the perpendicular parts of the ray and the centre
    dp = d - de[:, None] * e  # [n, 3]
    cp = cl.center - ce[:, None] * e  # [Q, 3]
    A = (dp * dp).sum(-1, keepdim=True).clamp_min(1e-12)
    B = dp @ cp.T
    C = (cp * cp).sum(-1) - cl.radius**2
    disc_c = B * B - A * C
    t_cyl = (B - disc_c.clamp_min(0).sqrt()) / A
    h = t_cyl * de[:, None] - ce  # height of the hit above the base
    cyl = (disc_c >= 0) & (t_cyl > near) & (h >= 0) & (h <= cl.height)
    # caps: the plane (x - c)·e = height, inside the radius
    ok = de.abs() > 1e-9
    t_cap = (ce + cl.height) / torch.where(ok, de, torch.ones_like(de))[:, None]
    P = t_cap[..., None] * d[:, None, :] - cl.center[None]  # [n, Q, 3]
    rho2 = (P * P).sum(-1) - ((P * e).sum(-1)) ** 2
    cap = ok[:, None] & (t_cap > near) & (rho2 <= cl.radius**2)
    t = torch.where((cl.kind == KIND_SPHERE) & sph, t_sph, inf)
    t = torch.where((cl.kind == KIND_CYLINDER) & cyl, t_cyl, t)
    return torch.where((cl.kind == KIND_CAP) & cap, t_cap, t)


def _clutter_surface(cl: _CameraClutter, q: Tensor, X: Tensor) -> tuple[Tensor, Tensor]:
    """Unit normals (camera frame, outward) and surface coordinates (around, up; metres) of the hits X
    [m, 3] (camera frame) on clutter surfaces q [m]."""
    kind, c, r = cl.kind[q], cl.center[q], cl.radius[q]
    e = cl.up
    rel = X - c
    up = rel @ e  # height above the base (cylinders, caps) / above the centre (spheres)
    perp = rel - up[:, None] * e
    n_sph = rel / r[:, None]
    n_cyl = perp / r[:, None]
    n = torch.where((kind == KIND_SPHERE)[:, None], n_sph, n_cyl)
    n = torch.where((kind == KIND_CAP)[:, None], e.expand_as(n), n)
    # angle around the vertical axis, measured in the world frame (view-independent texture coordinates)
    pw = perp @ cl.R_cw  # camera -> world: R_cw^T applied to row vectors
    around = torch.atan2(pw[:, 1], pw[:, 0]) * r
    local = torch.stack([around, up], -1)
    local = torch.where((kind == KIND_CAP)[:, None], pw[:, :2], local)  # the disc: world x, y offsets
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12), local


def _in_frustum(
    c: Tensor, au: Tensor, av: Tensor, half: Tensor, K: np.ndarray, H: int, W: int, near: float
) -> Tensor:
    """[R] bool: False only for rectangles that certainly miss the view (conservative)."""
    signs = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], dtype=c.dtype)
    corners = (
        c[:, None]
        + (signs[None, :, :1] * half[:, None, :1]) * au[:, None]
        + (signs[None, :, 1:] * half[:, None, 1:]) * av[:, None]
    )  # [R, 4, 3]
    z = corners[..., 2]
    behind = (z <= near).all(-1)
    # for corners in front, test the four side planes of the frustum (x/z, y/z bounds, with a margin)
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    x, y = corners[..., 0], corners[..., 1]
    left = (x < (-1 - cx) / fx * z).all(-1)
    right = (x > (W - cx) / fx * z).all(-1)
    top = (y < (-1 - cy) / fy * z).all(-1)
    bottom = (y > (H - cy) / fy * z).all(-1)
    return ~(behind | left | right | top | bottom)
