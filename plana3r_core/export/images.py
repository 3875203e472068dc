"""Per-view PNG deliverables: labels (uint16 ids), overlay (RGB), depth (uint16 mm), normals (RGB); and the
photos as view_NN.jpg inside the tool exports (colmap.zip, nerfstudio.zip)."""

from __future__ import annotations

import io
import struct
import zipfile
import zlib

import cv2
import numpy as np
from isal import isal_zlib

DEPTH_MAX_MM = 65535
JPEG_QUALITY = 95


def labels_png(labels: np.ndarray) -> bytes:
    """uint16 single-channel PNG of plane ids (0 = non-planar)."""
    if labels.ndim != 2:
        raise ValueError(f"labels must be [H, W], got {labels.shape}")
    if labels.size and int(labels.max()) > 65535:
        raise ValueError("labels do not fit uint16")
    return _encode(labels.astype(np.uint16, copy=False))


def rgb_png(rgb: np.ndarray) -> bytes:
    """RGB uint8 PNG."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected [H, W, 3] uint8, got {rgb.shape} {rgb.dtype}")
    return _encode(rgb)


def overlay_png(image: np.ndarray, labels: np.ndarray) -> bytes:
    """views/{k}/segmentation.png: the colour overlay of `labels` on the RGB image."""
    from plana3r_core.planes.segment import overlay

    return rgb_png(overlay(image, labels))


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """uint16 millimetres (rounded); 0 where invalid (<= 0, non-finite, or beyond 65.535 m)."""
    mm = np.asarray(depth_m, np.float64) * 1000.0
    np.rint(mm, out=mm)
    # zero outside (0, DEPTH_MAX_MM], in place: fmax takes NaN and negatives to 0, then OpenCV's threshold
    # (an exact copy of the values it keeps) zeroes everything above the limit, infinities included;
    # ~1/3 of the time of the equivalent np.where
    np.fmax(mm, 0.0, out=mm)
    if mm.size:
        flat = mm.reshape(-1)
        cv2.threshold(flat, DEPTH_MAX_MM, 0, cv2.THRESH_TOZERO_INV, dst=flat)
    return mm.astype(np.uint16)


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
    if rgb.size:  # black where zero, by a masked copy (a broadcast multiply is ~10x slower)
        rgb = cv2.copyTo(np.zeros_like(rgb), (nonzero == 0).view(np.uint8), rgb)
    return rgb


def normal_png(normal: np.ndarray) -> bytes:
    if normal.ndim != 3 or normal.shape[2] != 3:
        raise ValueError(f"normal must be [H, W, 3], got {normal.shape}")
    return rgb_png(normal_to_rgb(normal))


def read_png(data: bytes) -> np.ndarray:
    """Decode a PNG written here (uint16 stays uint16; colour comes back RGB)."""
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError("not a decodable PNG")
    return arr[..., ::-1].copy() if arr.ndim == 3 else arr


def _encode(arr: np.ndarray) -> bytes:
    """PNG of a uint8 / uint16 [H, W] or [H, W, 3] (RGB) array.

    Written here with the Sub row filter (one vectorised subtraction) and ISA-L's deflate at level 1:
    measured on a 640x480 photo-like overlay, 3 ms against 14-17 ms for OpenCV's libpng (zlib level 1,
    RLE, Paeth) at about 10% more bytes; the piecewise-constant maps come out smaller than before.
    (isal is a pinned dependency: there is no second, OpenCV-encoded path.)
    """
    if arr.dtype not in (np.uint8, np.uint16) or arr.ndim not in (2, 3) or arr.shape[2:] not in ((), (3,)):
        raise ValueError(f"cannot encode {arr.shape} {arr.dtype} as PNG")
    h, w = arr.shape[:2]
    channels = 1 if arr.ndim == 2 else 3
    if arr.dtype == np.uint16:
        raw = np.ascontiguousarray(arr, ">u2").view(np.uint8).reshape(h, w * 2 * channels)
        bpp, depth = 2 * channels, 16
    else:
        raw = np.ascontiguousarray(arr).reshape(h, w * channels)
        bpp, depth = channels, 8
    rows = np.empty((h, raw.shape[1] + 1), np.uint8)
    rows[:, 0] = 1  # filter type Sub: each byte minus the one bpp to its left (mod 256)
    rows[:, 1 : 1 + bpp] = raw[:, :bpp]
    np.subtract(raw[:, bpp:], raw[:, :-bpp], out=rows[:, 1 + bpp :])
    ihdr = struct.pack(">IIBBBBB", w, h, depth, 0 if channels == 1 else 2, 0, 0, 0)
    idat = isal_zlib.compress(rows, 1)
    return b"".join([_PNG_SIGNATURE, _chunk(b"IHDR", ihdr), _chunk(b"IDAT", idat), _chunk(b"IEND", b"")])


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def image_name(k: int) -> str:
    """The file name of view k (0-based) in the exports: view_01.jpg for the first view."""
    return f"view_{k + 1:02d}.jpg"


def jpeg_bytes(rgb: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb[..., :3], np.uint8)).save(buf, "JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def write_images(zf: zipfile.ZipFile, recon) -> None:
    """images/view_NN.jpg of every view into an open zip (stored: JPEG does not deflate)."""
    for k, view in enumerate(recon.views):
        zf.writestr(f"images/{image_name(k)}", jpeg_bytes(view.image), compress_type=zipfile.ZIP_STORED)
