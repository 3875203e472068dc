"""Resize + centre-crop of images, depth maps and intrinsics to a network size (exact K transform), and the
depth-map helpers of real and synthetic pairs alike (normals, window normals, two views' overlap).

Convention (ARCHITECTURE §3): pixel centres at integer coordinates.  Scaling an image by s maps a continuous
coordinate x to (x + 0.5)·s − 0.5, so fx' = s·fx and cx' = (cx + 0.5)·s − 0.5; cropping by (x0, y0)
subtracts the offset from the principal point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass(frozen=True)
class NetworkSize:
    """Long side and patch multiple of a model's input (tiny: 256, 16)."""

    long_side: int = 256
    multiple: int = 16

    def target(self, width: int, height: int) -> tuple[int, int, int, int]:
        """(resized W, H, cropped W, H) for an image of the given size."""
        s = self.long_side / max(width, height)
        rw, rh = max(round(width * s), self.multiple), max(round(height * s), self.multiple)
        return rw, rh, rw - rw % self.multiple, rh - rh % self.multiple


def scale_crop_intrinsics(K: np.ndarray, sx: float, sy: float, x0: float, y0: float) -> np.ndarray:
    K2 = np.asarray(K, float).copy()
    K2[0, 0] *= sx
    K2[0, 1] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K2[0, 2] + 0.5) * sx - 0.5 - x0
    K2[1, 2] = (K2[1, 2] + 0.5) * sy - 0.5 - y0
    return K2


def resize_crop(
    rgb: np.ndarray, depth: np.ndarray | None, K: np.ndarray, size: NetworkSize
) -> tuple[Tensor, Tensor | None, np.ndarray]:
    """rgb [H, W, 3] uint8, depth [H', W'] metres (any resolution with the same field of view, 0 = invalid).

    Returns rgb [3, h, w] float in [0, 1], depth [h, w] (nearest-valid resampling: no mixing across depth
    edges, invalid stays 0) and the network K.
    """
    H, W = rgb.shape[:2]
    rw, rh, cw, ch = size.target(W, H)
    return _resize_then_crop(rgb, depth, K, (rw, rh), ((rw - cw) // 2, (rh - ch) // 2, cw, ch))


def _resize_then_crop(
    rgb: np.ndarray, depth: np.ndarray | None, K: np.ndarray, resized: tuple[int, int], box: tuple[int, ...]
) -> tuple[Tensor, Tensor | None, np.ndarray]:
    """Scale rgb [H, W, 3] uint8 to `resized` (W', H'), crop box (x0, y0, w, h); depth (any resolution with
    the same field of view) sampled at the centres of the output pixels (nearest source pixel)."""
    H, W = rgb.shape[:2]
    (rw, rh), (x0, y0, cw, ch) = resized, box
    img = torch.from_numpy(np.array(rgb, copy=True)).permute(2, 0, 1)[None].float() / 255.0
    img = F.interpolate(img, size=(rh, rw), mode="bilinear", align_corners=False, antialias=True)[0]
    img = img[:, y0 : y0 + ch, x0 : x0 + cw].clamp(0, 1)
    K2 = scale_crop_intrinsics(K, rw / W, rh / H, x0, y0)
    d_out = None
    if depth is not None:
        d = torch.from_numpy(np.asarray(depth, np.float32))
        Hd, Wd = d.shape
        ys = ((torch.arange(ch) + y0 + 0.5) * (Hd / rh) - 0.5).round().long().clamp(0, Hd - 1)
        xs = ((torch.arange(cw) + x0 + 0.5) * (Wd / rw) - 0.5).round().long().clamp(0, Wd - 1)
        d_out = d[ys[:, None], xs[None, :]]
    return img, d_out, K2


def normals_from_depth(depth: Tensor, K: Tensor) -> Tensor:
    """Camera-frame normals [3, H, W] facing the camera from a z-depth map [H, W] by central differences
    of the back-projected points; 0 where a neighbour is invalid or the depth jumps (> 5 %)."""
    H, W = depth.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype), torch.arange(W, dtype=depth.dtype), indexing="ij"
    )
    X = torch.stack([(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth, depth], 0)
    dx = X[:, 1:-1, 2:] - X[:, 1:-1, :-2]
    dy = X[:, 2:, 1:-1] - X[:, :-2, 1:-1]
    n = torch.linalg.cross(dx, dy, dim=0)
    n = n / n.norm(dim=0, keepdim=True).clamp_min(1e-12)
    c = depth[1:-1, 1:-1]
    ok = c > 0
    for nb in (depth[1:-1, 2:], depth[1:-1, :-2], depth[2:, 1:-1], depth[:-2, 1:-1]):
        ok = ok & (nb > 0) & ((nb - c).abs() <= 0.05 * c)
    Xc = X[:, 1:-1, 1:-1]
    n = torch.where((n * Xc).sum(0, keepdim=True) > 0, -n, n) * ok
    out = torch.zeros(3, H, W, dtype=depth.dtype)
    out[:, 1:-1, 1:-1] = n
    return out


def cover_crop_geometry(width: int, height: int, out_w: int, out_h: int) -> tuple[float, int, int, int, int]:
    """(scale, resized W, resized H, x0, y0) that scale an image to cover out_w × out_h (one scale for both
    axes, so pixels stay square) and centre-crop it to exactly that size."""
    s = max(out_w / width, out_h / height)
    rw, rh = max(round(width * s), out_w), max(round(height * s), out_h)
    return s, rw, rh, (rw - out_w) // 2, (rh - out_h) // 2


def sample_depth_nearest(depth: Tensor, ys: Tensor, xs: Tensor) -> Tensor:
    """depth[ys, xs] on a grid of (continuous, pixel-centre) source coordinates, nearest pixel, clamped."""
    Hd, Wd = depth.shape[-2:]
    yi = ys.round().long().clamp(0, Hd - 1)
    xi = xs.round().long().clamp(0, Wd - 1)
    return depth[..., yi[:, None], xi[None, :]]


def crop_resize(
    img: Tensor, depth: Tensor | None, K: np.ndarray, box: tuple[int, int, int, int], out_w: int, out_h: int
) -> tuple[Tensor, Tensor | None, np.ndarray]:
    """Crop box (x0, y0, w, h) out of img [C, H, W] float (and depth [..., H, W], nearest) and resize the crop
    to out_w × out_h; K follows exactly (crop, then scale: c' = (c − x0 + 0.5)·s − 0.5)."""
    x0, y0, cw, ch = box
    H, W = img.shape[-2:]
    if x0 < 0 or y0 < 0 or x0 + cw > W or y0 + ch > H or cw < 1 or ch < 1:
        raise ValueError(f"crop box {box} outside a {W}x{H} image")
    sx, sy = out_w / cw, out_h / ch
    crop = img[None, :, y0 : y0 + ch, x0 : x0 + cw]
    if (cw, ch) != (out_w, out_h):
        crop = F.interpolate(crop, size=(out_h, out_w), mode="bilinear", align_corners=False, antialias=True)
    K2 = scale_crop_intrinsics(scale_crop_intrinsics(K, 1.0, 1.0, x0, y0), sx, sy, 0.0, 0.0)
    d_out = None
    if depth is not None:
        ys = y0 + (torch.arange(out_h, dtype=torch.float64) + 0.5) / sy - 0.5
        xs = x0 + (torch.arange(out_w, dtype=torch.float64) + 0.5) / sx - 0.5
        d_out = sample_depth_nearest(depth, ys, xs)
    return crop[0].clamp(0, 1), d_out, K2


def resize_crop_to(
    rgb: np.ndarray, depth: np.ndarray | None, K: np.ndarray, out_w: int, out_h: int
) -> tuple[Tensor, Tensor | None, np.ndarray]:
    """rgb [H, W, 3] uint8 (depth [H', W'] metres on the same field of view, any resolution) scaled to cover
    out_w × out_h and centre-cropped to it: rgb [3, out_h, out_w] in [0, 1], depth (nearest), exact K."""
    H, W = rgb.shape[:2]
    _, rw, rh, x0, y0 = cover_crop_geometry(W, H, out_w, out_h)
    return _resize_then_crop(rgb, depth, K, (rw, rh), (x0, y0, out_w, out_h))


def window_normals(depth: Tensor, K: Tensor, radius: int = 3, max_residual: float = 0.02,
                   min_valid: float = 0.6) -> Tensor:  # fmt: skip
    """Camera-frame normals [3, H, W] (facing the camera) of noisy sensor depth [H, W], from a plane fitted to
    each (2·radius+1)² window.  On a plane n·X = c the inverse depth is affine in the normalised image
    coordinates, 1/z = (n1·x + n2·y + n3)/c with x = (u − cx)/fx, y = (v − cy)/fy; so a linear least-squares
    fit of 1/z = α·x + β·y + γ over the window's valid pixels gives n ∝ (α, β, γ) (box filters + a closed-form
    3×3 solve per pixel: no eigen-decompositions; disparity noise of structured-light sensors is about
    constant, which is what this least-squares fit assumes).  0 where the centre is invalid, fewer than
    `min_valid` of the window is valid, or the fit's RMS residual exceeds `max_residual` × the centre's
    inverse depth (a depth edge or a non-planar surface)."""
    H, W = depth.shape
    d = depth.double()
    v, u = torch.meshgrid(torch.arange(H, dtype=d.dtype), torch.arange(W, dtype=d.dtype), indexing="ij")
    K = K.double()
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    m = (d > 0).to(d.dtype)
    q = torch.where(d > 0, 1.0 / d.clamp_min(1e-9), torch.zeros_like(d))
    feats = torch.stack([m, m * x, m * y, m * x * x, m * x * y, m * y * y, q, q * x, q * y, q * q])
    S = _box_mean(feats, radius)
    n0, sx, sy, sxx, sxy, syy, sq, sqx, sqy, sqq = S
    # normal equations A θ = b with A = [[sxx, sxy, sx], [sxy, syy, sy], [sx, sy, n0]], b = (sqx, sqy, sq)
    c00 = syy * n0 - sy * sy
    c01 = sy * sx - sxy * n0
    c02 = sxy * sy - syy * sx
    c11 = sxx * n0 - sx * sx
    c12 = sxy * sx - sxx * sy
    c22 = sxx * syy - sxy * sxy
    det = sxx * c00 + sxy * c01 + sx * c02
    ok_det = det.abs() > 1e-30
    det = torch.where(ok_det, det, torch.ones_like(det))
    a = (c00 * sqx + c01 * sqy + c02 * sq) / det
    b = (c01 * sqx + c11 * sqy + c12 * sq) / det
    g = (c02 * sqx + c12 * sqy + c22 * sq) / det
    rss = (sqq - (a * sqx + b * sqy + g * sq)).clamp_min(0) / n0.clamp_min(1e-9)  # mean squared residual
    ok = ok_det & (n0 >= min_valid) & (d > 0) & (rss.sqrt() <= max_residual * q)
    norm = (a * a + b * b + g * g).sqrt().clamp_min(1e-18)
    scale = torch.where(ok, -1.0 / norm, torch.zeros_like(norm))
    return torch.stack([a * scale, b * scale, g * scale]).to(depth.dtype)


def _box_mean(x: Tensor, r: int) -> Tensor:
    """Mean over the (2r+1)² window around each pixel of x [C, H, W] (zero padding, divided by the full window
    size), by running sums: O(1) per pixel whatever r."""
    C, H, W = x.shape
    k = 2 * r + 1
    p = F.pad(x, (r + 1, r, r + 1, r))  # one extra leading zero row/column for the differences
    c = p.cumsum(1).cumsum(2)
    return (c[:, k:, k:] - c[:, :-k, k:] - c[:, k:, :-k] + c[:, :-k, :-k]) / (k * k)


def overlap_fraction(
    depth1: torch.Tensor,
    K1: torch.Tensor,
    depth2: torch.Tensor,
    K2: torch.Tensor,
    T_2_from_1: torch.Tensor,
    step: int = 4,
    rel_tol: float = 0.02,
) -> float:
    """Fraction of view-1 pixels (grid every `step`) visible in view 2 with agreeing depth."""
    H, W = depth1.shape
    v, u = torch.meshgrid(torch.arange(0, H, step), torch.arange(0, W, step), indexing="ij")
    z = depth1[v, u]
    ok = z > 0
    X = torch.stack([(u - K1[0, 2]) / K1[0, 0] * z, (v - K1[1, 2]) / K1[1, 1] * z, z], -1)
    Y = X @ T_2_from_1[:3, :3].T + T_2_from_1[:3, 3]
    zz = Y[..., 2]
    front = zz > 1e-3
    pu = torch.round(K2[0, 0] * Y[..., 0] / zz.clamp_min(1e-3) + K2[0, 2]).long()
    pv = torch.round(K2[1, 1] * Y[..., 1] / zz.clamp_min(1e-3) + K2[1, 2]).long()
    inside = front & (pu >= 0) & (pu < W) & (pv >= 0) & (pv < H)
    d2 = depth2[pv.clamp(0, H - 1), pu.clamp(0, W - 1)]
    agree = inside & ((d2 - zz).abs() <= rel_tol * zz)
    return float((agree & ok).sum()) / max(int(ok.sum()), 1)
