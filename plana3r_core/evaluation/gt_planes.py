"""Ground-truth planes and the true floor normal of a view, fitted to its true (sensor) depth.

Real sets carry no plane annotation, so (as PlaneRCNN did for ScanNet, there on the meshes) the planes are
fitted to the depth:

* `gt_planes(depth, K)` — multi-plane RANSAC with region growing (`plana3r_core.data.planefit.fit_planes`,
  whose module doc gives the method) on every `STEP`-th pixel, with its named parameters:
  inlier distance `DIST_ABS` + `DIST_REL` · z² (1 cm + 2 cm at 2 m), normal within `ANGLE_TOL_DEG` (15°),
  planes of at least `MIN_REGION_FRACTION` (1 %) of the image as one 4-connected region, at most
  `MAX_PLANES` (24), `HYPOTHESES` (64) seeds a round, depth up to `MAX_DEPTH_M`.  Every full-resolution
  pixel then takes the label of its sample (nearest), kept only where its own point lies within the inlier
  distance of that plane (so boundaries are at full resolution and invalid depth stays 0).
  Returns `GtPlanes`: `labels` [H, W] (0 = not planar, 1..P) and per plane `normals` [P, 3] (unit, camera
  frame, facing the camera) and `offsets` [P] with n·X = offset.
* `true_floor_normal(depth, K)` — the gravity truth of `plana3r eval` (the rule of
  shared/reference/room_axes.md): RANSAC (`FLOOR_DRAWS` draws of 3 points on every `FLOOR_STEP`-th pixel)
  for a plane whose normal lies within `UPRIGHT_DEG` (35°) of the camera's up axis (−y), inliers within
  `FLOOR_INLIER_M` (3 cm) scored by MSAC (truncated squared distance: a precise plane beats a tilted one
  through two parallel surfaces), refit by SVD on its inliers until they stop changing (at most
  `FLOOR_REFITS`), at least `FLOOR_MIN_FRACTION` (8 %) of the valid points.  The draws may lie up to
  `DRAW_MARGIN_DEG` past the gate and the refitted normal must lie within it: otherwise a floor just past
  35° (a camera pitched down that far) would give a tilted plane through part of it.  Returns the unit
  normal facing up (camera frame), or None when no horizontal surface is seen.  Any large horizontal
  surface (floor, table, ceiling) gives the same normal: the vertical.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plana3r_core.data import planefit
from plana3r_core.data.planefit import fit_planes

STEP = 2  # fit on every STEP-th pixel (rows and columns)
DIST_ABS = planefit.DIST_ABS
DIST_REL = planefit.DIST_REL
ANGLE_TOL_DEG = planefit.ANGLE_TOL_DEG
MIN_REGION_FRACTION = planefit.MIN_REGION_FRACTION
MAX_PLANES = planefit.MAX_PLANES
HYPOTHESES = planefit.HYPOTHESES
MAX_DEPTH_M = 10.0

UPRIGHT_DEG = 35.0
FLOOR_INLIER_M = 0.03
FLOOR_MIN_FRACTION = 0.08
FLOOR_DRAWS = 500
FLOOR_STEP = 4
FLOOR_REFITS = 10
DRAW_MARGIN_DEG = 10.0  # draws up to UPRIGHT_DEG + this: a floor just past the gate is found, then refused
UP = np.array([0.0, -1.0, 0.0])


@dataclass
class GtPlanes:
    labels: np.ndarray  # [H, W] int32, 0 = not planar, planes 1..P
    normals: np.ndarray  # [P, 3] unit, camera frame, facing the camera
    offsets: np.ndarray  # [P] n·X = offset (metres)


def _points(depth: np.ndarray, K: np.ndarray, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points [H', W', 3] of every step-th pixel and their validity."""
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0)
    v, u = np.mgrid[0 : d.shape[0] : step, 0 : d.shape[1] : step].astype(np.float64)
    z = d[::step, ::step]
    X = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    return X, (z > 0) & (z <= MAX_DEPTH_M)


def gt_planes(depth: np.ndarray, K: np.ndarray, seed: int = 0) -> GtPlanes:
    """The true planes of one view (module doc); depth: [H, W] metres (0 / NaN invalid), K of its pixels."""
    K = np.asarray(K, np.float64)
    d = np.nan_to_num(np.asarray(depth, np.float64), nan=0.0)
    H, W = d.shape
    Ks = K.copy()
    Ks[:2] /= STEP  # pixel centres at integers: a stride-STEP sampling has c' = c / STEP
    fit = fit_planes(d[::STEP, ::STEP], Ks, seed=seed, max_depth=MAX_DEPTH_M)
    X, valid = _points(d, K)
    lab = np.repeat(np.repeat(fit.labels, STEP, 0), STEP, 1)[:H, :W]
    labels = np.zeros((H, W), np.int32)
    if len(fit.normals):
        has = valid & (lab > 0)
        n = fit.normals[lab[has] - 1]
        dist = np.abs((X[has] * n).sum(1) - fit.offsets[lab[has] - 1])
        z = X[has][:, 2]
        keep = dist <= DIST_ABS + DIST_REL * z**2
        idx = np.flatnonzero(has)[keep]
        labels.reshape(-1)[idx] = lab.reshape(-1)[idx]
    return GtPlanes(labels, fit.normals, fit.offsets)


def _svd_normal(P: np.ndarray) -> tuple[np.ndarray, float]:
    mu = P.mean(0)
    n = np.linalg.svd(P - mu, full_matrices=False)[2][-1]
    return n, float(n @ mu)


def true_floor_normal(depth: np.ndarray | None, K: np.ndarray, seed: int = 0) -> np.ndarray | None:
    """The unit up normal of the largest horizontal surface in the true depth (module doc), or None."""
    if depth is None:
        return None
    X, valid = _points(depth, np.asarray(K, np.float64), FLOOR_STEP)
    P = X[valid]
    if len(P) < 100:
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(P), (FLOOR_DRAWS, 3))
    A, B, C = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    N = np.cross(B - A, C - A)
    norm = np.linalg.norm(N, axis=1)
    ok = norm > 1e-9
    N, A = N[ok] / norm[ok, None], A[ok]
    N *= np.sign(N @ UP + 1e-12)[:, None]
    up = np.cos(np.radians(UPRIGHT_DEG + DRAW_MARGIN_DEG)) <= N @ UP  # the refit is gated at UPRIGHT_DEG
    N, A = N[up], A[up]
    if not len(N):
        return None
    best_n, best_c, best_cost = None, 0.0, np.inf
    for chunk in range(0, len(N), 100):  # MSAC cost (truncated squared distance), in chunks of 100 draws
        n, a = N[chunk : chunk + 100], A[chunk : chunk + 100]
        cost = np.minimum((P @ n.T - (n * a).sum(1)) ** 2, FLOOR_INLIER_M**2).sum(0)
        m = int(cost.argmin())
        if cost[m] < best_cost:
            best_n, best_c, best_cost = n[m], float(n[m] @ a[m]), float(cost[m])
    n, c = best_n, best_c
    for _ in range(FLOOR_REFITS):  # refit by SVD on the inliers until they stop changing
        inl = np.abs(P @ n - c) < FLOOR_INLIER_M
        if inl.sum() < 3:
            return None
        n, c = _svd_normal(P[inl])
        if np.array_equal(inl, np.abs(P @ n - c) < FLOOR_INLIER_M):
            break
    if (np.abs(P @ n - c) < FLOOR_INLIER_M).sum() < FLOOR_MIN_FRACTION * len(P):
        return None
    if n @ UP < 0:
        n = -n
    return n if n @ UP >= np.cos(np.radians(UPRIGHT_DEG)) else None
