"""Chamfer distance and F-score between reconstructed planes and ground-truth depth points.

Sampling (deterministic, seeded):
* prediction: `n_samples` points drawn uniformly by area over the plane rectangles (a rectangle is picked
  with probability ∝ its area, then a uniform point inside it) -- `sample_rectangles`;
* ground truth: the valid pixels of the GT depth maps back-projected with the GT intrinsics and moved into
  camera 1 with the GT poses (`depth_points`), then subsampled uniformly to at most `n_samples` points.

With d(x, S) the Euclidean distance from x to its nearest neighbour in S (KD-tree):
    accuracy     = mean_{p ∈ pred} d(p, gt)        completeness = mean_{g ∈ gt} d(g, pred)
    chamfer      = (accuracy + completeness) / 2   (Chamfer-L1, metres)
    precision(τ) = frac{p : d(p, gt) < τ}          recall(τ) = frac{g : d(g, pred) < τ}
    F(τ)         = 2 P R / (P + R)                 τ = 0.05 m and 0.10 m by default
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from plana3r_core.reconstruction import Reconstruction

DEFAULT_TAUS_M = (0.05, 0.10)


@dataclass
class ChamferFScore:
    chamfer_m: float
    accuracy_m: float
    completeness_m: float
    precision: dict[float, float] = field(default_factory=dict)
    recall: dict[float, float] = field(default_factory=dict)
    fscore: dict[float, float] = field(default_factory=dict)
    n_pred: int = 0
    n_gt: int = 0


def sample_rectangles(
    centers: np.ndarray, rotations: np.ndarray, radii: np.ndarray, n: int, seed: int = 0
) -> np.ndarray:
    """[n, 3] points uniform by area over rectangles (centres [P,3], rotations [P,3,3], radii [P,2])."""
    centers, rotations, radii = (np.asarray(a, np.float64) for a in (centers, rotations, radii))
    area = 4 * radii[:, 0] * radii[:, 1]
    if len(area) == 0 or area.sum() <= 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    k = rng.choice(len(area), size=n, p=area / area.sum())
    st = rng.uniform(-1, 1, (n, 2)) * radii[k]
    return centers[k] + rotations[k][:, :, 0] * st[:, :1] + rotations[k][:, :, 1] * st[:, 1:]


def depth_points(
    depth: np.ndarray, K: np.ndarray, T_1_from_k: np.ndarray, max_depth: float = 10.0
) -> np.ndarray:
    """[N, 3] camera-1 points of the valid pixels (0 < z <= max_depth) of a z-depth map."""
    depth = np.asarray(depth, np.float64)
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0) & (depth <= max_depth))
    z = depth[v, u]
    rays = np.stack([u, v, np.ones_like(u)], 1).astype(np.float64) @ np.linalg.inv(K).T
    X = rays * z[:, None]
    T = np.asarray(T_1_from_k, np.float64)
    return X @ T[:3, :3].T + T[:3, 3]


def subsample(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def chamfer_fscore(
    pred: np.ndarray, gt: np.ndarray, taus: tuple[float, ...] = DEFAULT_TAUS_M
) -> ChamferFScore:
    pred = np.asarray(pred, np.float64).reshape(-1, 3)
    gt = np.asarray(gt, np.float64).reshape(-1, 3)
    if len(pred) == 0 or len(gt) == 0:
        raise ValueError("chamfer_fscore needs non-empty point sets")
    d_pred = cKDTree(gt).query(pred)[0]
    d_gt = cKDTree(pred).query(gt)[0]
    acc, comp = float(d_pred.mean()), float(d_gt.mean())
    out = ChamferFScore(
        chamfer_m=(acc + comp) / 2, accuracy_m=acc, completeness_m=comp, n_pred=len(pred), n_gt=len(gt)
    )
    for tau in taus:
        p = float((d_pred < tau).mean())
        r = float((d_gt < tau).mean())
        out.precision[tau], out.recall[tau] = p, r
        out.fscore[tau] = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return out


def reconstruction_points(recon: Reconstruction, n: int = 20000, seed: int = 0) -> np.ndarray:
    """[n, 3] area-uniform samples of a reconstruction's planes (camera 1 frame).

    Uses the primitives snapped onto their instance planes (`recon.plane_primitives`) that belong to an
    instance; before the plane stage has run, all raw primitives.
    """
    prims = recon.plane_primitives if recon.plane_primitives is not None else recon.primitives
    keep = np.ones(len(prims), bool) if recon.primitive_plane is None else recon.primitive_plane > 0
    C = prims.centers.detach().cpu().double().numpy()[keep]
    R = prims.rotations.detach().cpu().double().numpy()[keep]
    r = prims.radii.detach().cpu().double().numpy()[keep]
    return sample_rectangles(C, R, r, n, seed)


def gt_points(
    depths: list[np.ndarray], Ks: list[np.ndarray], T_1_from_k: list[np.ndarray], n: int = 20000,
    max_depth: float = 10.0, seed: int = 0,
) -> np.ndarray:  # fmt: skip
    """[<= n, 3] ground-truth points of several views' depth maps in camera 1's frame, subsampled."""
    pts = [depth_points(d, K, T, max_depth) for d, K, T in zip(depths, Ks, T_1_from_k, strict=True)]
    return subsample(np.concatenate(pts) if pts else np.zeros((0, 3)), n, seed)
