"""The resolution of a reconstruction's per-view maps: bounded, so that a job's memory and time follow the
number of views, not the megapixels of the upload.

The network works at 256-512 px; only the per-view outputs (rendered depth / normal / alpha, labels, the
PNGs) are made at the image's own resolution. An image whose long side is over `MAX_OUTPUT_SIDE` is
therefore resized (area-averaging) to that long side before anything else, and its intrinsics with it,
exactly (pixel centres at integer coordinates: u' + 0.5 = s (u + 0.5), the convention of
`plana3r_core.inputs.preprocess`). A view's K, width and height in the result describe its maps.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

MAX_OUTPUT_SIDE = 2048
"""Default long side (pixels) of the per-view output maps; larger images are scaled down to it."""


def bounded_size(height: int, width: int, max_side: int | None) -> tuple[int, int]:
    """(h, w) of the maps of a `height` x `width` image: unchanged when its long side fits `max_side`."""
    long = max(height, width)
    if max_side is None or long <= max_side:
        return height, width
    s = max_side / long
    return max(1, round(height * s)), max(1, round(width * s))


def scale_intrinsics(K: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """K of a `src_hw` image -> K of the same image resized to `dst_hw` (exact, integer pixel centres)."""
    sy, sx = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    A = np.array([[sx, 0.0, (sx - 1) / 2], [0.0, sy, (sy - 1) / 2], [0.0, 0.0, 1.0]], dtype=np.float64)
    return A @ np.asarray(K, dtype=np.float64)


def bound_view(
    image: np.ndarray, K: np.ndarray | None, max_side: int | None = MAX_OUTPUT_SIDE
) -> tuple[np.ndarray, np.ndarray | None]:
    """(image, K) with the image's long side at most `max_side` (None: unchanged), K scaled with it."""
    H, W = image.shape[:2]
    h, w = bounded_size(H, W, max_side)
    if (h, w) == (H, W):
        return image, K
    small = Image.fromarray(np.ascontiguousarray(image)).resize((w, h), Image.Resampling.BOX)
    out = np.asarray(small, dtype=np.uint8)
    return out, None if K is None else scale_intrinsics(K, (H, W), (h, w))
