"""Procedural textures (anchored to each rectangle's own plane coordinates) and Lambertian shading.

Textures and lighting depend only on the surface point, never on the camera, so the two views of a pair see
the same surface appearance (what a matcher needs); only exposure, sensor noise and blur differ per view.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from plana3r_core.data.phototex import PhotoBank
from plana3r_core.data.raycast import RayHits
from plana3r_core.data.scene import (
    PATTERN_BLOTCH,
    PATTERN_CHECKER,
    PATTERN_DOTS,
    PATTERN_STRIPES,
    PATTERN_TILES,
    PATTERN_WOOD,
    SceneRects,
)


def _hash(a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    """Deterministic pseudo-random values in [0, 1) from integer-valued float tensors."""
    h = torch.sin(a * 12.9898 + b * 78.233 + c * 37.719) * 43758.5453
    return h - torch.floor(h)


def _value_noise(noise: Tensor, which: Tensor, x: Tensor, y: Tensor) -> Tensor:
    """Smooth periodic value noise in [-1, 1]: bilinear (smoothstep) lookup of noise[which] at (x, y)."""
    S = noise.shape[-1]
    flat = noise.reshape(-1)
    x0 = torch.floor(x)
    y0 = torch.floor(y)
    fx = x - x0
    fy = y - y0
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    ix = x0.long() % S
    iy = y0.long() % S
    ix1 = (ix + 1) % S
    iy1 = (iy + 1) % S
    base = which * S * S

    def g(yy: Tensor, xx: Tensor) -> Tensor:
        return flat[base + yy * S + xx]

    top = g(iy, ix) * (1 - fx) + g(iy, ix1) * fx
    bot = g(iy1, ix) * (1 - fx) + g(iy1, ix1) * fx
    return top * (1 - fy) + bot * fy


def albedo(scene: SceneRects, hits: RayHits, photos: PhotoBank | None = None) -> Tensor:
    """[H, W, 3] surface colour in [0, 1] (0 where nothing is hit).  Rectangles with a real-photo texture
    (`scene.photo`, phototex.py) take their colour from `photos` instead of their procedural pattern."""
    H, W = hits.depth.shape
    rect = hits.rect.reshape(-1)
    valid = rect >= 0
    idx = rect.clamp_min(0)
    mat = torch.as_tensor(scene.surface_material(), dtype=torch.float32)[idx]  # [N, 12]
    pattern = mat[:, 0].long()
    ts = float(scene.texture_scale)
    scale = mat[:, 1].clamp_min(1e-3) * ts
    ang = mat[:, 2]
    namp, nscale, nid = mat[:, 3], mat[:, 4].clamp_min(1e-3) * ts, mat[:, 5].long()
    c1, c2 = mat[:, 6:9], mat[:, 9:12]
    lu, lv = hits.local.reshape(-1, 2).unbind(-1)
    x = (lu * torch.cos(ang) - lv * torch.sin(ang)) / scale
    y = (lu * torch.sin(ang) + lv * torch.cos(ang)) / scale
    noise = torch.as_tensor(scene.noise)
    rid = idx.float()
    n1 = _value_noise(noise, nid, lu / nscale + 7.3 * rid, lv / nscale + 3.1 * rid)
    n2 = _value_noise(noise, (nid + 1) % noise.shape[0], 4 * lu / nscale, 4 * lv / nscale)
    mix = torch.zeros_like(x)
    stripes = 0.5 + 0.5 * torch.tanh(6 * torch.sin(2 * math.pi * x))
    checker = ((torch.floor(x) + torch.floor(y)) % 2 == 0).float()
    fxx, fyy = x - torch.floor(x), y - torch.floor(y)
    grout = ((fxx < 0.06) | (fyy < 0.06)).float()
    tile_var = _hash(torch.floor(x), torch.floor(y), rid) * 0.5
    tiles = torch.maximum(grout, tile_var)
    plank = torch.floor(y * 0.5)
    grain = 0.5 + 0.5 * torch.sin(2 * math.pi * (y * 3.0 + 1.5 * n1 + 0.2 * x + _hash(plank, rid, rid) * 7))
    seam = torch.maximum(
        ((y * 0.5 - plank) < 0.04).float(), (((x * 0.25 + _hash(plank, rid, 0 * rid)) % 1.0) < 0.02).float()
    )
    wood = torch.maximum(0.6 * grain, seam)
    blotch = 0.5 + 0.5 * torch.tanh(4 * _value_noise(noise, nid, x * 2 + 5.0, y * 2 + 11.0))
    dots = ((fxx - 0.5) ** 2 + (fyy - 0.5) ** 2 < 0.09).float()
    for kind, val in (
        (PATTERN_STRIPES, stripes),
        (PATTERN_CHECKER, checker),
        (PATTERN_TILES, tiles),
        (PATTERN_WOOD, wood),
        (PATTERN_BLOTCH, blotch),
        (PATTERN_DOTS, dots),
    ):
        mix = torch.where(pattern == kind, val, mix)
    col = c1 * (1 - mix[:, None]) + c2 * mix[:, None]
    # fine, non-periodic grain (a few cm) so that every surface has some local texture to match
    grain_size = 0.03 * ts
    n3 = _value_noise(
        noise, (nid + 2) % noise.shape[0], lu / grain_size + 13.0 * rid, lv / grain_size + 5.0 * rid
    )
    col = col * (1 + (namp * (0.7 * n1 + 0.3 * n2) + 0.12 * n3)[:, None])
    if photos is not None and scene.photo is not None:  # (clutter is never photo-textured)
        col = _photo_albedo(col, scene, photos, idx, lu, lv, n1)
    col = col.clamp(0, 1) * valid[:, None]
    return col.reshape(H, W, 3)


def _photo_albedo(
    col: Tensor, scene: SceneRects, photos: PhotoBank, idx: Tensor, lu: Tensor, lv: Tensor, n1: Tensor
) -> Tensor:
    """`col` with the photo-textured rectangles' pixels replaced by their patch (linear light, γ 2.2),
    modulated by the same low-frequency noise as the procedural textures (uneven lighting / dirt)."""
    ph = torch.as_tensor(scene.surface_photo(), dtype=torch.float32)[idx]  # [N, 4]
    use = ph[:, 0] >= 0
    if not bool(use.any()):
        return col
    patch, tile = ph[use, 0], ph[use, 1].clamp_min(1e-3)
    x = (lu[use] - ph[use, 2]) / tile
    y = (ph[use, 3] - lv[use]) / tile  # image rows go down, the plane's v goes up
    rgb = photos.lookup(patch, x, y).pow(2.2) * (1 + 0.1 * n1[use])[:, None]
    out = col.clone()
    out[use] = rgb
    return out


def shading(scene: SceneRects, hits: RayHits, T_world_from_cam: np.ndarray) -> Tensor:
    """[H, W] irradiance factor: ambient + Σ lights Lambert / distance falloff (view-independent)."""
    R = torch.as_tensor(np.asarray(T_world_from_cam)[:3, :3], dtype=torch.float32)
    n_w = hits.normal_cam @ R.T  # facing this camera; flip-invariant below via |n·l| on the lit side
    X = hits.point_world
    total = torch.full(hits.depth.shape, scene.ambient)
    # the lit side is the side the light is on; cameras inside the room see that same side
    for lx, ly, lz, power in scene.lights:
        L = torch.tensor([lx, ly, lz], dtype=torch.float32) - X
        dist2 = (L * L).sum(-1).clamp_min(1e-4)
        cos = ((n_w * L).sum(-1) / dist2.sqrt()).clamp_min(0)
        total = total + float(power) * cos / (1 + 0.25 * dist2)
    return total


def photograph(rgb_linear: Tensor, rng: np.random.Generator) -> Tensor:
    """Per-view camera effects on a linear [H, W, 3] image → [3, H, W] in [0, 1]."""
    H, W, _ = rgb_linear.shape
    gain = float(rng.uniform(0.7, 1.3))
    wb = torch.as_tensor(1 + rng.normal(0, 0.03, 3), dtype=torch.float32)
    img = 1 - torch.exp(-rgb_linear * gain * wb * 1.6)  # soft tone curve
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, W), indexing="ij")
    img = img * (1 - float(rng.uniform(0.0, 0.25)) * (xx**2 + yy**2)[..., None] / 2)
    img = img.permute(2, 0, 1)[None]
    sigma = float(rng.uniform(0.3, 0.9))
    k = torch.exp(-(torch.arange(-2, 3, dtype=torch.float32) ** 2) / (2 * sigma**2))
    k = k / k.sum()
    img = F.conv2d(
        F.pad(img, (2, 2, 0, 0), mode="replicate"), k.view(1, 1, 1, 5).expand(3, 1, 1, 5), groups=3
    )
    img = F.conv2d(
        F.pad(img, (0, 0, 2, 2), mode="replicate"), k.view(1, 1, 5, 1).expand(3, 1, 5, 1), groups=3
    )
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    img = img[0] + torch.randn(img.shape[1:], generator=gen) * float(rng.uniform(0.003, 0.02))
    return img.clamp(0, 1)
