"""Trajectory errors of N posed views (T_1_from_k as 4x4), for the N-view evaluation.

    umeyama(src, dst)           similarity (s, R, t) minimising sum ||dst - (s R src + t)||² (Umeyama 1991)
    trajectory_errors(pred, gt) ATE after that similarity, its scale, the ratio of the path lengths

ATE: root mean square distance, metres, between the ground-truth camera centres and the predicted ones after
the similarity alignment (the shape of the trajectory, whatever its scale). Scale: the fitted s (ground truth
= s x prediction; 1 = metric); `scale_error` = |log s| reads as a relative error (0.1 ~ 10 %). Path-length
ratio: sum of the predicted steps between consecutive centres over the ground truth's. Rotation: the mean
angle of R_gtᵀ R_pred (no alignment: both trajectories are in camera 1's frame, where it is the identity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class TrajectoryErrors:
    ate_m: float  # RMSE of the centres after the similarity alignment
    scale: float  # fitted similarity scale (ground truth / prediction)
    scale_error: float  # |log scale|
    length_ratio: float  # predicted path length / ground-truth path length
    rotation_deg: float  # mean rotation error of the views (both trajectories start at camera 1 = identity)


def umeyama(
    src: np.ndarray, dst: np.ndarray, with_scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) with dst ≈ s R src + t for point sets [N, 3] (N >= 3, or 2 with a degenerate rotation)."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var = float((xs**2).sum() / len(src))
    s = float(np.trace(np.diag(D) @ S) / var) if with_scale and var > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


def trajectory_errors(pred: list[np.ndarray], gt: list[np.ndarray]) -> TrajectoryErrors:
    """pred, gt: per view T_1_from_k (camera k -> camera 1, metres), same order."""
    cp = np.array([np.asarray(T)[:3, 3] for T in pred], np.float64)
    cg = np.array([np.asarray(T)[:3, 3] for T in gt], np.float64)
    s, R, t = umeyama(cp, cg)
    ate = float(np.sqrt(np.mean(np.sum((cg - (s * cp @ R.T + t)) ** 2, axis=1))))
    lp = float(np.linalg.norm(np.diff(cp, axis=0), axis=1).sum())
    lg = float(np.linalg.norm(np.diff(cg, axis=0), axis=1).sum())
    rot = [
        np.degrees(np.arccos(np.clip((np.trace(Tg[:3, :3].T @ Tp[:3, :3]) - 1) / 2, -1.0, 1.0)))
        for Tp, Tg in zip(pred, gt, strict=True)
    ]
    return TrajectoryErrors(ate, s, abs(float(np.log(s))) if s > 0 else float("inf"),
                            lp / lg if lg > 0 else float("nan"), float(np.mean(rot)))  # fmt: skip
