"""Relative pose errors (metric two-view poses, T_1_from_k as 4x4).

Per pair:
    rotation error     = angle of R_predᵀ R_gt, degrees (arccos((trace - 1)/2), clipped)
    translation error  = ||t_pred - t_gt||, metres (metric: no scale alignment)
    translation angle  = angle between t_pred and t_gt, degrees (0 when either is below 1 mm)

Summary over pairs: median and mean of each, and accuracies = fraction of pairs under each threshold
(rotation 5/10/15/30°, translation 0.1/0.25/0.5 m, translation angle 5/10/15/30°; strict "<").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ROT_THRESHOLDS_DEG = (5.0, 10.0, 15.0, 30.0)
TRANS_THRESHOLDS_M = (0.1, 0.25, 0.5)
TANGLE_THRESHOLDS_DEG = (5.0, 10.0, 15.0, 30.0)


@dataclass
class PoseErrors:
    rotation_deg: float
    translation_m: float
    translation_angle_deg: float


@dataclass
class PoseSummary:
    n: int
    rotation_median_deg: float
    rotation_mean_deg: float
    translation_median_m: float
    translation_mean_m: float
    translation_angle_median_deg: float
    translation_angle_mean_deg: float
    rotation_acc: dict[float, float] = field(default_factory=dict)
    translation_acc: dict[float, float] = field(default_factory=dict)
    translation_angle_acc: dict[float, float] = field(default_factory=dict)


def _angle_deg(cos: float) -> float:
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def relative_pose_error(T_pred: np.ndarray, T_gt: np.ndarray) -> PoseErrors:
    T_pred = np.asarray(T_pred, np.float64)
    T_gt = np.asarray(T_gt, np.float64)
    if T_pred.shape != (4, 4) or T_gt.shape != (4, 4):
        raise ValueError("poses must be 4x4")
    if not (np.isfinite(T_pred).all() and np.isfinite(T_gt).all()):
        raise ValueError("poses must be finite")
    dR = T_pred[:3, :3].T @ T_gt[:3, :3]
    rot = _angle_deg((np.trace(dR) - 1.0) / 2.0)
    tp, tg = T_pred[:3, 3], T_gt[:3, 3]
    trans = float(np.linalg.norm(tp - tg))
    npn, ngn = np.linalg.norm(tp), np.linalg.norm(tg)
    tang = 0.0 if min(npn, ngn) < 1e-3 else _angle_deg(float(tp @ tg) / (npn * ngn))
    return PoseErrors(rot, trans, tang)


def summarize_pose(
    errors: list[PoseErrors], rot_thresholds: tuple[float, ...] = ROT_THRESHOLDS_DEG,
    trans_thresholds: tuple[float, ...] = TRANS_THRESHOLDS_M,
    tangle_thresholds: tuple[float, ...] = TANGLE_THRESHOLDS_DEG,
) -> PoseSummary:  # fmt: skip
    if not errors:
        raise ValueError("no pose errors to summarise")
    r = np.array([e.rotation_deg for e in errors])
    t = np.array([e.translation_m for e in errors])
    a = np.array([e.translation_angle_deg for e in errors])
    return PoseSummary(
        n=len(errors),
        rotation_median_deg=float(np.median(r)),
        rotation_mean_deg=float(r.mean()),
        translation_median_m=float(np.median(t)),
        translation_mean_m=float(t.mean()),
        translation_angle_median_deg=float(np.median(a)),
        translation_angle_mean_deg=float(a.mean()),
        rotation_acc={th: float((r < th).mean()) for th in rot_thresholds},
        translation_acc={th: float((t < th).mean()) for th in trans_thresholds},
        translation_angle_acc={th: float((a < th).mean()) for th in tangle_thresholds},
    )
