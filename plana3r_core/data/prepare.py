"""Resize + centre-crop of images, depth maps and intrinsics to a network size (exact K transform).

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
    x0, y0 = (rw - cw) // 2, (rh - ch) // 2
    img = torch.from_numpy(np.array(rgb, copy=True)).permute(2, 0, 1)[None].float() / 255.0
    img = F.interpolate(img, size=(rh, rw), mode="bilinear", align_corners=False, antialias=True)[0]
    img = img[:, y0 : y0 + ch, x0 : x0 + cw].clamp(0, 1)
    K2 = scale_crop_intrinsics(K, rw / W, rh / H, x0, y0)
    d_out = None
    if depth is not None:
        d = torch.from_numpy(np.asarray(depth, np.float32))
        Hd, Wd = d.shape
        # sample the depth map at the centres of the network pixels (nearest source pixel)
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
