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

import cv2
import numpy as np
import torch

from plana3r_core.planes.merge import MergeResult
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
    return _plane_maps(_prim_index(prim_id, len(plane_params)), plane_params, K, T_1_from_k)


def _prim_index(prim_id: np.ndarray, n_prims: int) -> np.ndarray:
    """prim_id as an index into per-primitive tables with one extra last row for "no primitive".

    -1 already wraps to the last row; anything else out of range is mapped to it explicitly.
    """
    prim_id = np.asarray(prim_id)
    if prim_id.size and (int(prim_id.min()) < -1 or int(prim_id.max()) >= n_prims):
        return np.where((prim_id >= 0) & (prim_id < n_prims), prim_id, -1)
    return prim_id


def _plane_maps(
    pid: np.ndarray, plane_params: np.ndarray, K: np.ndarray, T_1_from_k: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    H, W = pid.shape
    P = len(plane_params)
    R, t = T_1_from_k[:3, :3], T_1_from_k[:3, 3]
    n1, d1 = plane_params[:, :3], plane_params[:, 3]
    n_k = n1 @ R  # rows: (Rᵀ n)ᵀ
    d_k = d1 + n1 @ t
    # columns a, b, c, -d; the last row ("no primitive") is zero, so its depth is 0/0 = NaN -> invalid
    coef = np.zeros((4, P + 1), np.float32)
    coef[:3, :P] = (n_k @ np.linalg.inv(K)).T
    coef[3, :P] = d_k
    np.negative(coef[3], out=coef[3])
    normals = np.zeros((P + 1, 3), np.float32)
    normals[:P] = n_k
    u = np.arange(W, dtype=np.float32)[None, :]
    v = np.arange(H, dtype=np.float32)[:, None]
    denom = coef[0].take(pid)
    denom *= u
    denom += coef[1].take(pid) * v
    denom += coef[2].take(pid)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.divide(coef[3].take(pid), denom, out=denom)
        bad = ~((z > 0) & (z < np.inf))  # also NaN
    z[bad] = 0
    pid = np.where(bad, -1, pid)
    return z, normals.take(pid, axis=0)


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
    if n_planes >= 65536:
        raise ValueError(f"{n_planes} plane instances do not fit a uint16 label image")
    P = len(merged.primitive_plane)
    pid = _prim_index(prim_id, P)
    # per-primitive tables (last row: no primitive): pixel counts per primitive give those per instance
    plane_of = np.zeros(P + 1, np.int64)
    plane_of[:P] = merged.primitive_plane
    # pixels per primitive, shifted by one (pid + 1 = 0: no primitive; cheaper than pid % (P + 1))
    prim_px = np.bincount(pid.ravel() + 1, minlength=P + 1)
    counts = np.bincount(np.roll(plane_of, 1), weights=prim_px, minlength=n_planes + 1).astype(np.int64)
    keep = counts >= max(min_mask_pixels(min_mask_px, H, W), 1)
    keep[0] = False
    label_of = np.where(keep[plane_of], plane_of, 0).astype(np.uint16)
    labels = label_of.take(pid)
    depth, normal = _plane_maps(pid, merged.plane_params, np.asarray(view.K, np.float64), T_1_from_k)
    pixel_counts = {int(i): int(counts[i]) for i in np.flatnonzero(keep)}
    return ViewSegmentation(labels, depth, normal, pixel_counts)


def overlay(image: np.ndarray, labels: np.ndarray, alpha: float = 0.7) -> np.ndarray:
    """[H, W, 3] uint8 RGB: alpha·colour + (1 - alpha)·image on labelled pixels, the image elsewhere."""
    from plana3r_core.planes import palette

    if image.shape[:2] != labels.shape:
        raise ValueError(f"image {image.shape[:2]} and labels {labels.shape} differ in size")
    wa = int(round(alpha * 100))
    if labels.size == 0:
        return np.array(image, np.uint8)
    n_labels = int(labels.max()) + 1
    colours = palette.lookup_table(n_labels)
    img = np.ascontiguousarray(image, np.uint8)
    # colour image [H, W, 3]: one 4-byte gather per pixel (RGB0 packed in a uint32), then drop the 4th byte
    packed = np.zeros((n_labels, 4), np.uint8)
    packed[:, :3] = colours
    colour = packed.view(np.uint32).ravel().take(labels).view(np.uint8).reshape(*labels.shape, 4)
    colour = cv2.cvtColor(colour, cv2.COLOR_RGBA2RGB)
    out = blend_percent(colour, img, wa)
    cv2.copyTo(img, (labels == 0).view(np.uint8), out)  # unlabelled pixels: the image itself
    return out


def blend_percent(a: np.ndarray, b: np.ndarray, wa: int) -> np.ndarray:
    """round((wa·a + (100 - wa)·b) / 100), halves up, for uint8 arrays a, b of one shape (wa in 0..100).

    OpenCV's addWeighted computes wa/100·a + (100 - wa)/100·b + γ in single precision and rounds to nearest
    (ties to even).  The exact value is a multiple of 1/100 and the float error below 1e-4, so γ = 1/200
    turns ties into round-half-up without moving any other value across a rounding boundary (checked
    exhaustively in the tests).
    """
    if not 0 <= wa <= 100:
        raise ValueError(f"blend weight must be in 0..100 percent, got {wa}")
    return cv2.addWeighted(a, wa / 100, b, (100 - wa) / 100, 0.005)
