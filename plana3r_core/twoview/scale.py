"""Step 3 of the two-view stage: metric scale of a unit-baseline pose from the network's depth.

The inlier matches are triangulated (mid-point of the two rays) with the unit-baseline pose; every point
whose rays meet at an angle of at least `MIN_POINT_ANGLE_DEG`, in front of both cameras, gives two ratios:
network depth / triangulated depth in view 1 (at its pixel in image 1) and in view 2.  The scale (= the
baseline in metres) is the median of those ratios in log space; its spread is the normalised median
absolute deviation of the log ratios, and the confidence exp(-spread / `SPREAD_REF`) (1 = every point agrees,
0.37 at a spread of `SPREAD_REF`, i.e. a typical ratio ~28 % off the median).  Fewer than `MIN_POINTS` usable
ratios: no scale (the caller keeps the network's translation length).

When the photos show too little parallax for a translation direction (`pose.SOURCE_ROTATION`), the pair keeps
the network's translation, but not more of it than the photos allow: `parallax_length` is the factor (at most
1) that brings the parallax the network's translation would cause at the inliers (at the network's depth)
down to the median parallax the photos show. A network that predicts 20 cm of motion for a camera that only
turned is cut to what the image motion leaves room for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plana3r_core.twoview.pose import ray_angles_deg

MIN_POINT_ANGLE_DEG = 0.5  # triangulation angle below this: the point's depth is too uncertain
MIN_POINTS = 8  # usable depth ratios needed for a scale
SPREAD_REF = 0.25  # log-ratio spread at which the confidence is 1/e


@dataclass
class DepthMap:
    """A depth map (metres, 0 = none) and the affine from uploaded pixels to its pixel grid."""

    depth: np.ndarray  # [h, w] float
    affine: np.ndarray  # [3, 3]: homogeneous uploaded pixel -> map pixel

    def sample(self, p: np.ndarray) -> np.ndarray:
        """Depth at uploaded pixels p [M, 2] (nearest map pixel; 0 outside or where none)."""
        q = np.c_[p, np.ones(len(p))] @ self.affine.T
        return sample_nearest(self.depth, q[:, :2]).astype(np.float64, copy=False)


def sample_nearest(image: np.ndarray, px: np.ndarray, fill: float = 0) -> np.ndarray:
    """The values of image [h, w] at pixels px [M, 2] (x, y): the nearest pixel's, `fill` outside it."""
    u, v = np.rint(px[:, 0]).astype(np.int64), np.rint(px[:, 1]).astype(np.int64)
    h, w = image.shape[:2]
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(len(px), fill, dtype=image.dtype)
    out[ok] = image[v[ok], u[ok]]
    return out


@dataclass
class Triangulated:
    """Inlier points of a unit-baseline pose: camera-1 coordinates and their depths in both views."""

    X1: np.ndarray  # [M, 3] camera-1 frame (unit baseline)
    z1: np.ndarray  # [M]
    z2: np.ndarray  # [M]
    angle_deg: np.ndarray  # [M] triangulation angle
    index: np.ndarray  # [M] index into the matches


@dataclass
class Scale:
    value: float | None  # metres per unit baseline (None: no scale)
    confidence: float  # 0..1
    spread: float | None  # normalised MAD of the log ratios
    points: int  # usable ratios (both views together)


def triangulate(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, ...]:
    """Mid-point triangulation of normalised correspondences under x2 = R x1 + t.

    Returns (X1 [M, 3] in camera 1, z1, z2, angle_deg)."""
    C2 = -R.T @ t  # camera 2's centre in camera 1
    d1 = x1 / np.linalg.norm(x1, axis=1, keepdims=True)
    d2 = x2 @ R  # R^T x2: ray 2 in camera 1
    d2 /= np.linalg.norm(d2, axis=1, keepdims=True)
    b = np.einsum("ij,ij->i", d1, d2)
    p, q = d1 @ C2, d2 @ C2
    den = np.maximum(1 - b * b, 1e-12)
    lam1 = (p - b * q) / den
    lam2 = (b * p - q) / den
    X1 = 0.5 * (lam1[:, None] * d1 + C2 + lam2[:, None] * d2)
    z2 = (X1 @ R.T + t)[:, 2]
    angle = np.degrees(np.arccos(np.clip(b, -1.0, 1.0)))
    return X1, X1[:, 2], z2, angle


def triangulate_inliers(R, t, x1, x2, inliers: np.ndarray) -> Triangulated:
    idx = np.flatnonzero(inliers)
    X1, z1, z2, ang = triangulate(R, t, x1[idx], x2[idx])
    keep = (z1 > 0) & (z2 > 0) & (ang >= MIN_POINT_ANGLE_DEG)
    return Triangulated(X1[keep], z1[keep], z2[keep], ang[keep], idx[keep])


def metric_scale(
    tri: Triangulated, p1: np.ndarray, p2: np.ndarray, depth1: DepthMap, depth2: DepthMap
) -> Scale:
    """Robust scale from the network's depth at the triangulated inliers (p1, p2: all matches' pixels)."""
    n1 = depth1.sample(p1[tri.index])
    n2 = depth2.sample(p2[tri.index])
    ratios = np.concatenate([n1[n1 > 0] / tri.z1[n1 > 0], n2[n2 > 0] / tri.z2[n2 > 0]])
    if len(ratios) < MIN_POINTS:
        return Scale(None, 0.0, None, len(ratios))
    lr = np.log(ratios)
    med = float(np.median(lr))
    spread = float(1.4826 * np.median(np.abs(lr - med)))
    return Scale(float(np.exp(med)), float(np.exp(-spread / SPREAD_REF)), spread, len(ratios))


def parallax_length(
    R: np.ndarray, x1: np.ndarray, x2: np.ndarray, z1: np.ndarray, c2: np.ndarray
) -> float | None:
    """Factor (<= 1) for the network's camera-2 centre `c2` (camera-1 frame, metres) of a rotation-only pair.

    R: the matches' rotation (T_2_from_1); x1, x2: the inliers' normalised coordinates; z1: the network's
    depth at their view-1 pixels (0 = none). The parallax `c2` predicts at point X1 = z1 x1 is the angle
    between X1 and X1 - c2; the photos show the rotation-compensated ray angle. None: fewer than MIN_POINTS
    points with depth, or a network translation that predicts no parallax."""
    ok = z1 > 0
    if int(ok.sum()) < MIN_POINTS:
        return None
    X1 = x1[ok] * z1[ok, None]
    predicted = float(np.median(ray_angles_deg(np.eye(3), X1, X1 - np.asarray(c2, np.float64))))
    if predicted <= 0:
        return None
    measured = float(np.median(ray_angles_deg(R, x1[ok], x2[ok])))
    return min(1.0, measured / predicted)
