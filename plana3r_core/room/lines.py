"""Straight line segments of a photo and their interpretation planes (the input of `room.gravity`).

`detect_segments(image, K)`: OpenCV's LSD (`cv2.createLineSegmentDetector`, default refinement) on the
grey image; segments shorter than `MIN_LENGTH_FRACTION` of the image diagonal (20 px at 640×480) are dropped
(short segments are mostly texture and noise).  Each kept segment gets the unit normal of its
interpretation plane, the plane through the camera centre and the segment:
`n = normalise((K⁻¹ p1) × (K⁻¹ p2))` in the view's camera frame (OpenCV axes), with K the intrinsics in the
pixels of `image` (the uploaded K of the view).  A 3D line of direction d images onto a segment whose
normal satisfies n·d = 0, so a vanishing direction is the common null direction of its segments' normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MIN_LENGTH_FRACTION = 20.0 / 800.0  # of the image diagonal: 20 px at 640×480 (the probe of room_axes.md)
MIN_LENGTH_PX = 8.0  # never shorter than this (tiny images)


@dataclass
class Segments:
    """S line segments of one view (pixels of the image they were found in, camera frame of that view)."""

    p1: np.ndarray  # [S, 2] end points (x, y), pixels
    p2: np.ndarray  # [S, 2]
    length: np.ndarray  # [S] pixels
    normal: np.ndarray  # [S, 3] unit interpretation-plane normals, camera frame
    diagonal: float = 1.0  # the image diagonal (pixels): lengths / diagonal are comparable across views

    def __len__(self) -> int:
        return len(self.length)

    @property
    def weight(self) -> np.ndarray:
        """Each segment's vote: its length relative to the image diagonal."""
        return self.length / max(self.diagonal, 1.0)

    def image_angle_deg(self) -> np.ndarray:
        """[S] angle of each segment from the image's horizontal, 0..90°."""
        d = self.p2 - self.p1
        return np.degrees(np.arctan2(np.abs(d[:, 1]), np.abs(d[:, 0])))

    def rotated(self, R: np.ndarray) -> np.ndarray:
        """[S, 3] the normals in another frame (R: that frame from this view's camera frame)."""
        return self.normal @ np.asarray(R, np.float64).T


def _grey(image: np.ndarray) -> np.ndarray:
    im = np.asarray(image)
    if im.ndim == 3:
        im = cv2.cvtColor(np.ascontiguousarray(im[..., :3]), cv2.COLOR_RGB2GRAY)
    if im.dtype != np.uint8:
        im = np.clip(im, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(im)


def interpretation_normals(p1: np.ndarray, p2: np.ndarray, K: np.ndarray) -> np.ndarray:
    """[S, 3] unit normals of the planes through the camera centre and the segments p1-p2 (pixels)."""
    Kinv = np.linalg.inv(np.asarray(K, np.float64))
    r1 = np.c_[p1, np.ones(len(p1))] @ Kinv.T
    r2 = np.c_[p2, np.ones(len(p2))] @ Kinv.T
    n = np.cross(r1, r2)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def detect_segments(image: np.ndarray, K: np.ndarray, min_length_px: float | None = None) -> Segments:
    """The LSD segments of `image` (uint8 RGB or grey) longer than the gate, with their normals through K."""
    grey = _grey(image)
    H, W = grey.shape
    diagonal = float(np.hypot(H, W))
    gate = max(MIN_LENGTH_PX, MIN_LENGTH_FRACTION * diagonal) if min_length_px is None else min_length_px
    found = cv2.createLineSegmentDetector().detect(grey)[0]
    seg = np.zeros((0, 4)) if found is None else found.reshape(-1, 4).astype(np.float64)
    p1, p2 = seg[:, :2], seg[:, 2:]
    length = np.linalg.norm(p2 - p1, axis=1)
    keep = length >= gate
    p1, p2, length = p1[keep], p2[keep], length[keep]
    return Segments(p1, p2, length, interpretation_normals(p1, p2, K), diagonal)
