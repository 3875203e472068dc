"""Step 1 of the two-view stage: SIFT keypoint matches between two uploaded images.

Both images are converted to grey and downscaled (INTER_AREA) so that their long side is at most
`MATCH_LONG_SIDE`; SIFT keeps at most `MAX_KEYPOINTS` keypoints per image (an image giving fewer than
`LOW_TEXTURE_KEYPOINTS` is detected again with the lower contrast threshold `LOW_CONTRAST`); matches pass
Lowe's ratio test (`RATIO`) in both directions and a mutual (cross) check: keypoint i of image 1 and j of
image 2 are matched only when j is i's best match, i is j's best match, and both pass the ratio test.
Coordinates are returned in pixels of the images *as uploaded* (pixel centres at integer coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MATCH_LONG_SIDE = 640  # pixels: larger images are downscaled before SIFT
MAX_KEYPOINTS = 4000  # per image
RATIO = 0.8  # Lowe's ratio test (best / second-best descriptor distance)
MIN_KEYPOINTS = 8  # fewer keypoints in either image: no matching at all
LOW_TEXTURE_KEYPOINTS = 500  # fewer keypoints than this: detect again with the lower contrast threshold
CONTRAST = 0.04  # SIFT contrast threshold (OpenCV's default)
LOW_CONTRAST = 0.01  # ... for images that gave fewer than LOW_TEXTURE_KEYPOINTS keypoints


@dataclass
class Matches:
    """Putative correspondences p1[i] <-> p2[i] (uploaded pixels, float64 [M, 2])."""

    p1: np.ndarray
    p2: np.ndarray
    keypoints: tuple[int, int]  # SIFT keypoints found in image 1 and image 2

    def __len__(self) -> int:
        return int(self.p1.shape[0])

    @staticmethod
    def none(keypoints: tuple[int, int] = (0, 0)) -> Matches:
        return Matches(np.zeros((0, 2)), np.zeros((0, 2)), keypoints)


def _grey_scaled(image: np.ndarray, long_side: int) -> tuple[np.ndarray, float]:
    import cv2

    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    s = min(1.0, long_side / max(grey.shape[:2]))
    if s < 1.0:
        size = (max(1, round(grey.shape[1] * s)), max(1, round(grey.shape[0] * s)))
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        s = size[0] / image.shape[1]  # the scale actually applied (x; y differs by < 1 px)
    return grey, s


def _detect(image: np.ndarray, long_side: int, max_keypoints: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Keypoint positions in uploaded pixels [K, 2] and descriptors [K, 128] (None when none)."""
    import cv2

    grey, s = _grey_scaled(image, long_side)
    kps, desc = cv2.SIFT_create(nfeatures=max_keypoints, contrastThreshold=CONTRAST).detectAndCompute(
        grey, None
    )
    if len(kps) < LOW_TEXTURE_KEYPOINTS:  # weakly textured: accept weaker extrema
        sift = cv2.SIFT_create(nfeatures=max_keypoints, contrastThreshold=LOW_CONTRAST)
        kps, desc = sift.detectAndCompute(grey, None)
    if desc is None or not kps:
        return np.zeros((0, 2)), None
    pts = np.array([k.pt for k in kps], np.float64)
    # a canonical order (OpenCV's threads may emit the keypoints in any order; RANSAC sampling depends on it)
    order = np.lexsort(
        (np.array([k.angle for k in kps]), np.array([k.size for k in kps]), pts[:, 0], pts[:, 1])
    )
    pts, desc = pts[order], desc[order]
    return (pts + 0.5) / s - 0.5, desc  # downscaled pixel -> uploaded pixel (INTER_AREA maps pixel areas)


def _ratio_best(knn) -> np.ndarray:
    """Per query: index of the best train descriptor if it passes the ratio test, else -1."""
    best = np.full(len(knn), -1, np.int64)
    for i, m in enumerate(knn):
        if len(m) == 2 and m[0].distance < RATIO * m[1].distance:
            best[i] = m[0].trainIdx
    return best


def match_images(
    image1: np.ndarray,
    image2: np.ndarray,
    *,
    long_side: int = MATCH_LONG_SIDE,
    max_keypoints: int = MAX_KEYPOINTS,
) -> Matches:
    """Ratio-tested, mutually consistent SIFT matches between two uint8 RGB images (any sizes)."""
    import cv2

    pts1, d1 = _detect(image1, long_side, max_keypoints)
    pts2, d2 = _detect(image2, long_side, max_keypoints)
    counts = (len(pts1), len(pts2))
    if d1 is None or d2 is None or min(counts) < MIN_KEYPOINTS:
        return Matches.none(counts)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = _ratio_best(bf.knnMatch(d1, d2, k=2))
    bwd = _ratio_best(bf.knnMatch(d2, d1, k=2))
    i = np.flatnonzero(fwd >= 0)
    i = i[bwd[fwd[i]] == i]  # mutual check
    return Matches(pts1[i], pts2[fwd[i]], counts)
