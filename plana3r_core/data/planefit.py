"""Plane pseudo-labels fitted to a depth map (real sensor depth has no plane annotation).

`fit_planes(depth, K)` returns per-pixel plane ids (0 = no plane) and each plane's camera-frame (n, c) with
n·X = c (unit n facing the camera).  Method, sequential RANSAC with region growing:

1. back-project the valid pixels; per-pixel normals from a least-squares plane of each window
   (`prepare.window_normals`, 0 at edges and clutter);
2. repeat while enough pixels are left: draw HYPOTHESES seeds among the remaining pixels with a normal, each
   a plane through the seed point with the seed's normal; a pixel is an inlier when its point-to-plane
   distance is below `dist_tol(z) = DIST_ABS + DIST_REL · z²` (the depth noise of structured-light sensors
   grows with z²) and its normal (if any) is within ANGLE_TOL_DEG of the plane's; keep the hypothesis with
   the most inliers, refit the plane to its inliers (least squares, smallest eigenvector) and recompute them;
3. the inliers split into 4-connected regions; every region of at least MIN_REGION_FRACTION of the image
   becomes one plane (refitted to the region); smaller regions go back to the pool but their seeds are not
   tried again;
4. stop after MAX_PLANES planes or MAX_ROUNDS rounds, when no hypothesis reaches the minimum region, or when
   fewer than MIN_REGION_FRACTION of the image is left.

Thresholds (tested on synthetic rooms, where the true planes are known: tests/train/test_planefit.py):
DIST_ABS 0.01 m, DIST_REL 0.005 m⁻¹ (1 cm + 2 cm at 2 m, 8 cm at 4 m), ANGLE_TOL_DEG 15°,
MIN_REGION_FRACTION 0.01, HYPOTHESES 64, MAX_PLANES 24.  Deterministic for a given seed.  On exact synthetic
depth (3 rooms at 128×96) ≥ 97 % of the labelled pixels lie on their label's true plane and ≥ 85 % of the
pixels of large true planes are labelled; with σ = 0.002·z² noise ≥ 95 % / ≥ 50 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage

from plana3r_core.data.prepare import window_normals

DIST_ABS = 0.01
DIST_REL = 0.005
ANGLE_TOL_DEG = 15.0
MIN_REGION_FRACTION = 0.01
HYPOTHESES = 64
MAX_PLANES = 24
MAX_ROUNDS = 48  # RANSAC rounds per image (a round that grows no plane still costs one)


@dataclass
class PlaneFit:
    labels: np.ndarray  # [H, W] int32, 0 = no plane, planes 1..P
    normals: np.ndarray  # [P, 3] unit, camera frame, facing the camera
    offsets: np.ndarray  # [P] c of n·X = c (metres)

    def normal_map(self) -> np.ndarray:
        """[3, H, W] per-pixel normal of its plane (0 where no plane)."""
        out = np.zeros((3, *self.labels.shape), np.float32)
        m = self.labels > 0
        out[:, m] = self.normals[self.labels[m] - 1].T
        return out


def _refit(P: np.ndarray) -> tuple[np.ndarray, float]:
    mu = P.mean(0)
    _, vecs = np.linalg.eigh(np.cov((P - mu).T))
    n = vecs[:, 0]
    if n @ mu > 0:  # face the camera (the origin)
        n = -n
    return n, float(n @ mu)


def fit_planes(depth: np.ndarray | torch.Tensor, K: np.ndarray | torch.Tensor, seed: int = 0,
               max_depth: float = 10.0) -> PlaneFit:  # fmt: skip
    d = torch.as_tensor(depth, dtype=torch.float64)
    Kt = torch.as_tensor(K, dtype=torch.float64)
    H, W = d.shape
    nrm = window_normals(d, Kt, radius=3).permute(1, 2, 0).numpy().reshape(-1, 3)
    dn = d.numpy()
    K = Kt.numpy()
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    X = np.stack([(u - K[0, 2]) / K[0, 0] * dn, (v - K[1, 2]) / K[1, 1] * dn, dn], -1).reshape(-1, 3)
    z = dn.reshape(-1)
    valid = (z > 0) & (z <= max_depth) & np.isfinite(z)
    has_n = np.abs(nrm).sum(1) > 0
    tol = DIST_ABS + DIST_REL * z**2
    cos_tol = np.cos(np.radians(ANGLE_TOL_DEG))
    min_px = max(int(MIN_REGION_FRACTION * H * W), 8)
    labels = np.zeros(H * W, np.int32)
    free = valid.copy()
    seedable = valid & has_n
    rng = np.random.default_rng(seed)
    normals, offsets = [], []

    def inliers(n: np.ndarray, c: float) -> np.ndarray:
        dist = np.abs(X @ n - c)
        ok = free & (dist <= tol)
        return ok & (~has_n | (np.abs(nrm @ n) >= cos_tol))

    for _round in range(MAX_ROUNDS):
        if len(normals) >= MAX_PLANES or free.sum() < min_px:
            break
        cand = np.flatnonzero(seedable & free)
        if cand.size < min_px:
            break
        seeds = rng.choice(cand, size=min(HYPOTHESES, cand.size), replace=False)
        N = nrm[seeds]  # [h, 3]
        C = (N * X[seeds]).sum(1)
        dist = np.abs(X[free] @ N.T - C)  # [m, h]
        ok = dist <= tol[free][:, None]
        ok &= ~has_n[free][:, None] | (np.abs(nrm[free] @ N.T) >= cos_tol)
        best = int(ok.sum(0).argmax())
        if ok[:, best].sum() < min_px:
            break
        n, c = _refit(X[free][ok[:, best]])
        mask = inliers(n, c)
        regions, count = ndimage.label(mask.reshape(H, W))
        sizes = np.bincount(regions.reshape(-1), minlength=count + 1)
        grown = False
        for r in np.flatnonzero(sizes >= min_px):
            if r == 0:
                continue
            sel = regions.reshape(-1) == r
            n_r, c_r = _refit(X[sel])
            sel &= np.abs(X @ n_r - c_r) <= tol  # refitted region, points that still fit
            if sel.sum() < min_px:
                continue
            normals.append(n_r)
            offsets.append(c_r)
            labels[sel] = len(normals)
            free &= ~sel
            grown = True
            if len(normals) >= MAX_PLANES:
                break
        seedable &= ~mask  # seeds on this plane's small pieces are not tried again
        if not grown and not (seedable & free).any():
            break
    return PlaneFit(
        labels.reshape(H, W),
        np.asarray(normals, np.float64).reshape(-1, 3),
        np.asarray(offsets, np.float64),
    )
