"""Baselines computed in the same evaluation run.

* `identity_pose()` + `constant_depth(value)`: the trivial answer (no motion, one depth everywhere).  The
  constant is the median GT depth of the whole evaluated set (one number per set, not per image).
* `sift_essential_pose(...)`: classical two-view geometry: OpenCV SIFT, Lowe ratio test (0.8), essential
  matrix with RANSAC (1 px) on normalised coordinates (both cameras' K), `recoverPose` (cheirality); when
  OpenCV 5's classic five-point RANSAC asserts on a degenerate sample, its USAC RANSAC is used instead.  It
  gives a rotation and a unit translation direction only (no metric scale), so its translation *angle* is
  compared.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


def identity_pose() -> np.ndarray:
    return np.eye(4)


def constant_depth(shape: tuple[int, int], value: float) -> np.ndarray:
    return np.full(shape, float(value), np.float32)


@dataclass
class ClassicalPose:
    T_1_from_2: np.ndarray | None  # unit-norm translation; None when the estimate failed
    matches: int
    inliers: int


def _gray(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)


def sift_essential_pose(
    img1: np.ndarray,
    img2: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    ratio: float = 0.8,
    ransac_px: float = 1.0,
    max_features: int = 4000,
) -> ClassicalPose:
    """Relative pose camera 2 → camera 1 (translation direction only) from SIFT matches."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=max_features)
    k1, d1 = sift.detectAndCompute(_gray(img1), None)
    k2, d2 = sift.detectAndCompute(_gray(img2), None)
    if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
        return ClassicalPose(None, 0, 0)
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if len(good) < 8:
        return ClassicalPose(None, len(good), 0)
    p1 = np.float64([k1[m.queryIdx].pt for m in good])
    p2 = np.float64([k2[m.trainIdx].pt for m in good])
    n1 = cv2.undistortPoints(p1[:, None], np.asarray(K1, float), None)[:, 0]
    n2 = cv2.undistortPoints(p2[:, None], np.asarray(K2, float), None)[:, 0]
    f = 0.25 * (K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1])
    res = None
    # OpenCV 5's classic RANSAC five-point solver can assert on degenerate minimal samples (solvePoly); then
    # the same estimate is retried with its USAC RANSAC framework
    for method in (cv2.RANSAC, cv2.USAC_DEFAULT):
        try:
            E, mask = cv2.findEssentialMat(
                n1, n2, np.eye(3), method=method, prob=0.999, threshold=ransac_px / f
            )
            if E is None or E.shape[0] < 3 or E.shape[1] != 3:
                return ClassicalPose(None, len(good), 0)
            E = E[:3]  # several stacked solutions: the best comes first
            res = cv2.recoverPose(E, n1, n2, np.eye(3), mask=mask)
            break
        except cv2.error as err:
            log.debug("essential matrix (method %d) failed: %s", method, err)
    if res is None:
        return ClassicalPose(None, len(good), 0)
    inl, R, t, _ = res
    if inl < 5:
        return ClassicalPose(None, len(good), int(inl))
    # OpenCV: x2 = R x1 + t (camera 1 -> camera 2); we want camera 2 -> camera 1
    T_2_from_1 = np.eye(4)
    T_2_from_1[:3, :3] = R
    T_2_from_1[:3, 3] = t[:, 0] / max(np.linalg.norm(t), 1e-12)
    T = np.linalg.inv(T_2_from_1)
    T[:3, 3] /= max(np.linalg.norm(T[:3, 3]), 1e-12)
    return ClassicalPose(T, len(good), int(inl))
