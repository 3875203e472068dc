"""Per-view PNG deliverables: labels (uint16 ids), overlay (RGB), depth (uint16 mm), normals (RGB)."""

from __future__ import annotations

import cv2
import numpy as np

DEPTH_MAX_MM = 65535


def labels_png(labels: np.ndarray) -> bytes:
    """uint16 single-channel PNG of plane ids (0 = non-planar)."""
    if labels.ndim != 2:
        raise ValueError(f"labels must be [H, W], got {labels.shape}")
    if labels.size and int(labels.max()) > 65535:
        raise ValueError("labels do not fit uint16")
    return _encode(np.ascontiguousarray(labels.astype(np.uint16)))


def rgb_png(rgb: np.ndarray, photo: bool = True) -> bytes:
    """RGB uint8 PNG (`photo` picks the row filter suited to camera images)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected [H, W, 3] uint8, got {rgb.shape} {rgb.dtype}")
    return bgr_png(rgb[..., ::-1], photo=photo)


def bgr_png(bgr: np.ndarray, photo: bool = True) -> bytes:
    """The same PNG from the pixels in BGR channel order (OpenCV's; no channel swap needed)."""
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise ValueError(f"expected [H, W, 3] uint8, got {bgr.shape} {bgr.dtype}")
    return _encode(np.ascontiguousarray(bgr), photo=photo)


def overlay_png(image: np.ndarray, labels: np.ndarray) -> bytes:
    """views/{k}/segmentation.png: the colour overlay of `labels` on the RGB image."""
    from plana3r_core.segment import overlay

    return bgr_png(overlay(image, labels, bgr=True))


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """uint16 millimetres (rounded); 0 where invalid (<= 0, non-finite, or beyond 65.535 m)."""
    d = np.asarray(depth_m, np.float64)
    with np.errstate(invalid="ignore"):
        mm = np.rint(d * 1000.0)
        ok = (mm > 0) & (mm <= DEPTH_MAX_MM)  # False for NaN
    return np.where(ok, mm, 0).astype(np.uint16)


def depth_png(depth_m: np.ndarray) -> bytes:
    if depth_m.ndim != 2:
        raise ValueError(f"depth must be [H, W], got {depth_m.shape}")
    return _encode(depth_to_mm(depth_m))


def normal_to_rgb(normal: np.ndarray) -> np.ndarray:
    """uint8 RGB = round((n + 1) / 2 · 255); 0 where the normal is zero / invalid."""
    n = np.ascontiguousarray(normal, np.float32)
    if not np.isfinite(n).all():
        n = np.where(np.isfinite(n), n, 0)
    t = np.clip(n, -1, 1)  # new array: the caller's normals are not modified below
    t += 1
    t *= 127.5
    t += 0.5  # round half up
    rgb = t.astype(np.uint8)
    # zero normal (±0 in all three components), from the bits: much faster than n.any(-1)
    bits = n.view(np.uint32)
    nonzero = bits[..., 0] | bits[..., 1]
    nonzero |= bits[..., 2]
    nonzero <<= 1  # drop the sign bit
    rgb *= (nonzero != 0)[..., None]
    return rgb


def normal_png(normal: np.ndarray) -> bytes:
    if normal.ndim != 3 or normal.shape[2] != 3:
        raise ValueError(f"normal must be [H, W, 3], got {normal.shape}")
    return rgb_png(normal_to_rgb(normal), photo=False)


def read_png(data: bytes) -> np.ndarray:
    """Decode a PNG written here (uint16 stays uint16; colour comes back RGB)."""
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError("not a decodable PNG")
    return arr[..., ::-1].copy() if arr.ndim == 3 else arr


def _encode(arr: np.ndarray, photo: bool = False) -> bytes:
    # zlib level 1 with the RLE strategy and one fixed row filter (no per-row filter search): Paeth for
    # photo-like images, Sub for the piecewise-constant label / depth / normal maps.  Measured on a real
    # 640x480 view: 25-60% faster than the default adaptive filter at about the same size.
    params = [
        cv2.IMWRITE_PNG_COMPRESSION, 1,
        cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
        cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH if photo else cv2.IMWRITE_PNG_FILTER_SUB,
    ]  # fmt: skip
    ok, buf = cv2.imencode(".png", arr, params)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
