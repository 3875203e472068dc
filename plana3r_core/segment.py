"""Per-view plane segmentation, depth and normal maps from merged plane instances.

For each view k, at the uploaded resolution:

1. the *flattened* primitives (snapped onto their instance planes by the merge) are rendered in hard mode;
   the renderer's `prim_id` (max-weight contributor, -1 = none) maps every pixel to a primitive, and the
   primitive's instance id gives the label (0 = non-planar: no primitive, or one that belongs to no
   instance).  Rendering the refitted primitives once, for labels *and* depth, fixes the published
   code's mismatch (segmentation from the pre-refit render, depth from the post-refit one);
2. instances with fewer than `min_mask_px · (H·W) / (512·384)` pixels in the view are unlabelled there;
3. depth and normals are analytic from each pixel's plane: its instance plane, or the primitive's own
   plane when it belongs to none.  With the plane n·X + d = 0 moved into camera k (n_k = R_1kᵀ n,
   d_k = d + n·t_1k) the z-depth at pixel (u, v) is z = -d_k / (n_k · K⁻¹(u, v, 1)ᵀ); normals are n_k
   (facing the camera).  Pixels with no primitive, or a non-positive / non-finite depth, get 0.

Labels are *global* instance ids, the same in every view and in result.json / the GLB.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from plana3r_core.merge import MergeResult
from plana3r_core.reconstruction import ViewResult

log = logging.getLogger(__name__)

REFERENCE_PIXELS = 512 * 384  # min_mask_px is stated at this resolution


@dataclass
class ViewSegmentation:
    labels: np.ndarray  # [H, W] uint16
    depth: np.ndarray  # [H, W] float32 metres, 0 = none
    normal: np.ndarray  # [H, W, 3] float32 camera-k unit normals, 0 = none
    pixel_counts: dict[int, int]  # instance id -> labelled pixels (after the min-size filter)


def min_mask_pixels(min_mask_px: int, height: int, width: int) -> int:
    """The minimum segment size for a view of this size (min_mask_px is given at 512x384)."""
    return int(round(min_mask_px * height * width / REFERENCE_PIXELS))


def render_prim_ids(
    merged: MergeResult, K: np.ndarray, T_k_from_1: np.ndarray, height: int, width: int, backend: str | None
) -> np.ndarray:
    """[H, W] int64 index of the primitive seen at each pixel (-1 = none), hard mode."""
    from plana3r_core.render import render_primitives

    prims = merged.flattened
    if len(prims) == 0:
        return np.full((height, width), -1, np.int64)
    dt, dev = prims.centers.dtype, prims.centers.device
    out = render_primitives(
        prims.centers.detach(),
        prims.quats.detach(),
        prims.radii.detach(),
        torch.as_tensor(K, dtype=dt, device=dev),
        torch.as_tensor(T_k_from_1, dtype=dt, device=dev),
        height,
        width,
        hard=True,
        backend=backend,
    )
    return out.prim_id.cpu().numpy().astype(np.int64)


def plane_maps(
    prim_id: np.ndarray, plane_params: np.ndarray, K: np.ndarray, T_1_from_k: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Analytic depth [H, W] and normals [H, W, 3] (camera k) from per-primitive planes (frame 1).

    Per primitive, n_k·K⁻¹(u, v, 1)ᵀ = a·(u, v, 1) with a = n_kᵀ K⁻¹, so each pixel needs one gathered
    row and a dot product (float32 over the image, coefficients in float64).
    """
    H, W = prim_id.shape
    P = len(plane_params)
    R, t = T_1_from_k[:3, :3], T_1_from_k[:3, 3]
    n1, d1 = plane_params[:, :3], plane_params[:, 3]
    n_k = n1 @ R  # rows: (Rᵀ n)ᵀ
    d_k = d1 + n1 @ t
    coef = np.zeros((P + 1, 4), np.float32)  # row P: "no primitive" (pid = -1 wraps to it)
    coef[:P, :3] = n_k @ np.linalg.inv(K)
    coef[:P, 3] = d_k
    normals = np.zeros((P + 1, 3), np.float32)
    normals[:P] = n_k
    pid = np.where(prim_id >= 0, prim_id, P)
    c = coef[pid]  # [H, W, 4]
    u = np.arange(W, dtype=np.float32)[None, :]
    v = np.arange(H, dtype=np.float32)[:, None]
    denom = c[..., 0] * u + c[..., 1] * v + c[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = -c[..., 3] / denom
    ok = np.isfinite(z) & (z > 0) & (pid < P)
    depth = np.where(ok, z, 0).astype(np.float32)
    normal = np.where(ok[..., None], normals[pid], 0).astype(np.float32)
    return depth, normal


def segment_view(
    view: ViewResult, merged: MergeResult, min_mask_px: int, backend: str | None = None,
    prim_id: np.ndarray | None = None,
) -> ViewSegmentation:  # fmt: skip
    """Labels, depth and normals of one view (`prim_id` may be given to skip the render)."""
    H, W = view.height, view.width
    T_1_from_k = np.asarray(view.T_1_from_k, np.float64)
    if prim_id is None:
        T_k_from_1 = np.linalg.inv(T_1_from_k)
        prim_id = render_prim_ids(merged, np.asarray(view.K, np.float64), T_k_from_1, H, W, backend)
    if prim_id.shape != (H, W):
        raise ValueError(f"prim_id has shape {prim_id.shape}, view {view.index} is {H}x{W}")
    n_planes = len(merged.planes)
    lut = np.concatenate([[0], merged.primitive_plane]).astype(np.int64)  # index pid + 1
    labels = lut[prim_id + 1]
    counts = np.bincount(labels.ravel(), minlength=n_planes + 1)
    keep = counts >= max(min_mask_pixels(min_mask_px, H, W), 1)
    keep[0] = False
    labels = np.where(keep[labels], labels, 0)
    if n_planes >= 65536:
        raise ValueError(f"{n_planes} plane instances do not fit a uint16 label image")
    depth, normal = plane_maps(prim_id, merged.plane_params, np.asarray(view.K, np.float64), T_1_from_k)
    pixel_counts = {int(i): int(counts[i]) for i in np.flatnonzero(keep)}
    return ViewSegmentation(labels.astype(np.uint16), depth, normal, pixel_counts)


def overlay(image: np.ndarray, labels: np.ndarray, alpha: float = 0.7) -> np.ndarray:
    """[H, W, 3] uint8: alpha·colour + (1 - alpha)·image on labelled pixels, the image elsewhere."""
    from plana3r_core import palette

    if image.shape[:2] != labels.shape:
        raise ValueError(f"image {image.shape[:2]} and labels {labels.shape} differ in size")
    # integer blend, round(a·colour + (1 - a)·image) with a in 1/100 steps, through a pre-scaled lookup table
    wa = int(round(alpha * 100))
    lut = palette.lookup_table(int(labels.max()) + 1 if labels.size else 1).astype(np.uint16) * wa
    blend = ((lut[labels] + (100 - wa) * image.astype(np.uint16) + 50) // 100).astype(np.uint8)
    return np.where((labels > 0)[..., None], blend, image).astype(np.uint8)
