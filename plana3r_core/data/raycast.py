"""Exact ray casting of rectangle scenes: per pixel the nearest rectangle hit along the pixel's ray.

Pixel (u, v) is evaluated at its integer coordinates (ARCHITECTURE §3), so the ray of pixel (u, v) is
K⁻¹·(u, v, 1) with z = 1 and the ray parameter at the hit is directly the camera z-depth.
Decals (layer 1) win ties against the coplanar surface they lie on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from plana3r_core.data.scene import SceneRects

_DECAL_BIAS = 1e-4  # metres; ordering bias only, the returned depth is exact
_CHUNK = 12288  # pixels per chunk (bounds the [pixels x rects] temporaries)


@dataclass
class RayHits:
    """Per-pixel hits, shapes [H, W, ...].  rect = -1 and depth = 0 where no rectangle is hit."""

    depth: Tensor  # [H, W] float32 camera z (metres)
    rect: Tensor  # [H, W] int64 rectangle index
    normal_cam: Tensor  # [H, W, 3] float32 unit normal in the camera frame, facing the camera
    local: Tensor  # [H, W, 2] float32 in-plane coordinates (metres) along the rectangle's u, v axes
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
        depth[s : s + _CHUNK] = torch.where(found, t.gather(1, best[:, None])[:, 0], torch.zeros(()))
        rect[s : s + _CHUNK] = torch.where(found, best, torch.full_like(best, -1))
    valid = rect >= 0
    idx = rect.clamp_min(0)
    rect = torch.where(valid, ids[idx] if len(ids) else rect, rect)
    X = rays * depth[:, None]
    nc = n[idx]
    nc = torch.where((nc * rays).sum(-1, keepdim=True) > 0, -nc, nc)  # face the camera
    local = torch.stack([(X * au[idx]).sum(-1) - u_dot_c[idx], (X * av[idx]).sum(-1) - v_dot_c[idx]], -1)
    Xw = X @ torch.as_tensor(T[:3, :3]).float().T + torch.as_tensor(T[:3, 3]).float()
    zero = ~valid[:, None]
    return RayHits(
        depth=depth.reshape(H, W),
        rect=rect.reshape(H, W),
        normal_cam=nc.masked_fill(zero, 0).reshape(H, W, 3).float(),
        local=local.masked_fill(zero, 0).reshape(H, W, 2).float(),
        point_world=Xw.masked_fill(zero, 0).reshape(H, W, 3).float(),
    )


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
