"""Image preparation for the network and the exact pixel mapping back to the uploaded resolution.

Follows the published loader (reference §6.1): resize so that the long side is `long_side` (LANCZOS when
shrinking, BICUBIC when enlarging; new size = round(dim * long_side / long)), then a centred crop whose sides
are multiples of 16 (square images are cropped to a 4:3 height), pixels normalised to [-1, 1].

Unlike the published code, intrinsics are transformed *exactly* (pixel centres at integer coordinates, crop
offsets included), in both directions:

    resize by s (PIL maps pixel areas):  u' + 0.5 = s (u + 0.5)   =>  u' = s u + (s - 1) / 2
    crop at (left, top):                 u'' = u' - left

so `K_net = affine @ K_uploaded` with the affine A = [[sx, 0, ox], [0, sy, oy], [0, 0, 1]] and back with A^-1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image

from plana3r_core.inputs.intrinsics import Intrinsics
from plana3r_core.inputs.photo import load_image  # noqa: F401  (its owner is inputs.photo; kept for callers)

if TYPE_CHECKING:  # torch is imported where it is used: `plan_geometry` is read by the API (no torch)
    from torch import Tensor

MIN_TOKENS_PER_SIDE = 2  # HPPA's gradient needs at least a 2x2 low-resolution grid


@dataclass(frozen=True)
class Geometry:
    """How one uploaded image maps onto the network input."""

    uploaded_size: tuple[int, int]  # (H, W) as uploaded
    resized_size: tuple[int, int]  # (H, W) after the resize
    crop: tuple[int, int, int, int]  # (left, top, right, bottom) in resized pixels
    network_size: tuple[int, int]  # (H, W) fed to the network (multiples of the patch size)

    @property
    def scale(self) -> tuple[float, float]:
        """(sx, sy) of the resize."""
        (H, W), (h, w) = self.uploaded_size, self.resized_size
        return w / W, h / H

    @property
    def affine(self) -> np.ndarray:
        """[3, 3] affine: homogeneous uploaded pixel -> network pixel (integer pixel centres)."""
        sx, sy = self.scale
        left, top = self.crop[:2]
        return np.array(
            [[sx, 0.0, (sx - 1) / 2 - left], [0.0, sy, (sy - 1) / 2 - top], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def intrinsics_to_network(self, K: np.ndarray) -> np.ndarray:
        """Intrinsics in uploaded pixels -> network pixels."""
        return self.affine @ np.asarray(K, dtype=np.float64)

    def intrinsics_to_uploaded(self, K_net: np.ndarray) -> np.ndarray:
        """Intrinsics in network pixels -> uploaded pixels (exact inverse of `intrinsics_to_network`)."""
        return np.linalg.solve(self.affine, np.asarray(K_net, dtype=np.float64))

    def pixels_to_uploaded(self, uv: np.ndarray) -> np.ndarray:
        """Network pixel coordinates [..., 2] -> uploaded pixel coordinates [..., 2]."""
        sx, sy = self.scale
        left, top = self.crop[:2]
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([(uv[..., 0] + left + 0.5) / sx - 0.5, (uv[..., 1] + top + 0.5) / sy - 0.5], axis=-1)


def plan_geometry(height: int, width: int, long_side: int = 512, patch: int = 16) -> Geometry:
    """The published resize + centre crop for an uploaded H x W image (reference §6.1)."""
    if height < 1 or width < 1:
        raise ValueError(f"image size must be positive, got {height}x{width}")
    long = max(height, width)
    w1, h1 = round(width * long_side / long), round(height * long_side / long)
    cx, cy = w1 // 2, h1 // 2
    half_unit = patch // 2
    halfw = ((2 * cx) // patch) * half_unit
    halfh = ((2 * cy) // patch) * half_unit
    if w1 == h1:  # square -> 4:3 (rounded down to the patch grid)
        halfh = (3 * halfw // 4) // half_unit * half_unit
    net_h, net_w = 2 * halfh, 2 * halfw
    if min(net_h, net_w) < MIN_TOKENS_PER_SIDE * patch:
        raise ValueError(
            f"image of {width}x{height} pixels is too small or too elongated: it crops to {net_w}x{net_h} "
            f"at the working resolution (long side {long_side}); at least "
            f"{MIN_TOKENS_PER_SIDE * patch} pixels per side are needed"
        )
    crop = (cx - halfw, cy - halfh, cx + halfw, cy + halfh)
    return Geometry((height, width), (h1, w1), crop, (net_h, net_w))


def check_image(image: object, index: int = 0) -> np.ndarray:
    """A [H, W, 3] uint8 RGB array, or a clear error."""
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image {index}: expected a numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image {index}: expected shape [H, W, 3] (RGB), got {list(image.shape)}")
    if image.dtype != np.uint8:
        raise ValueError(f"image {index}: expected dtype uint8, got {image.dtype}")
    return image


def prepare_image(image: np.ndarray, long_side: int = 512, patch: int = 16) -> tuple[Tensor, Geometry]:
    """uint8 RGB [H, W, 3] -> (network tensor [3, h, w] in [-1, 1], geometry)."""
    import torch

    image = check_image(image)
    H, W = image.shape[:2]
    geo = plan_geometry(H, W, long_side, patch)
    h1, w1 = geo.resized_size
    pil = Image.fromarray(np.ascontiguousarray(image))
    if (h1, w1) != (H, W):
        resample = Image.Resampling.LANCZOS if max(h1, w1) < max(H, W) else Image.Resampling.BICUBIC
        pil = pil.resize((w1, h1), resample)
    pil = pil.crop(geo.crop)
    arr = np.asarray(pil, dtype=np.float32) / 255.0
    tensor = torch.from_numpy(arr).permute(2, 0, 1) * 2 - 1
    return tensor.contiguous(), geo


def check_intrinsics(K: object, height: int, width: int, index: int = 0) -> np.ndarray:
    """A usable pinhole K [3, 3] for a `height` x `width` image (rules: `plana3r_core.inputs.intrinsics`)."""
    return Intrinsics.from_matrix(K, index).checked(width, height, index).matrix()
