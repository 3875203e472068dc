"""Plane recall by depth, normal and offset, exactly as the PlaneNet / PlaneAE / PlaneTR evaluation.

Label convention of these functions (the benchmark's): planes are labelled 0..K-1 and non-planar pixels
`non_planar` (20 in the benchmark); K = number of distinct labels, minus one if `non_planar` occurs (labels
are assumed contiguous).  `labels_to_planetr` converts our label images (0 = non-planar, ids >= 1) to it.

Depth (`plane_recall_depth`, thresholds 0, 0.05, ..., 0.60 m indoors; 0..12 m by 1 outdoors):
  I_ij = |GT_i ∩ P_j|; planeDiff_ij = mean |gt_depth - pred_depth| over GT_i ∩ P_j (1 where empty);
  IoU_ij = I_ij / max(|GT_i ∪ P_j|, 1e-4); match_ij = IoU_ij > 0.5;
  minDiff_i = min_j planeDiff_ij over matches (1e6 if none);
  pixel recall(t) = Σ_i min(Σ_j I_ij [planeDiff_ij <= t] match_ij, |GT_i|) / Σ_i |GT_i|;
  plane recall(t) = #{i : minDiff_i <= t} / #GT planes.
Normal / offset (`plane_recall_normal`, `plane_recall_offset`; params in the n/d convention, |p| = 1/offset):
  for each GT plane i, the first predicted label j (ascending) with IoU > 0.5 (IoU = 1 when both masks are
  empty) is its match; error = angle(p_i, p_j) in degrees (thresholds linspace(0, 30, 13)) or
  |1/|p_i| - 1/|p_j|| · 1000 in mm (linspace(0, 300, 13)); plane recall(t) = #{matched i : error < t} / #GT,
  pixel recall(t) = Σ_{matched i, error < t} |GT_i ∩ P_j| / Σ_i |GT_i|.
Each returns `PlaneRecall`: thresholds, pixel_recall [T], and counts [T, 3] = (#recalled GT planes, #GT
planes, #predicted planes), so that plane recall = counts[:, 0] / counts[:, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEPTH_THRESHOLDS_INDOOR = np.linspace(0.0, 0.6, 13)
DEPTH_THRESHOLDS_OUTDOOR = np.arange(0.0, 13.0, 1.0)
NORMAL_THRESHOLDS_DEG = np.linspace(0.0, 30.0, 13)
OFFSET_THRESHOLDS_MM = np.linspace(0.0, 300.0, 13)


@dataclass
class PlaneRecall:
    thresholds: np.ndarray  # [T]
    pixel_recall: np.ndarray  # [T]
    counts: np.ndarray  # [T, 3]: recalled GT planes, GT planes, predicted planes

    @property
    def plane_recall(self) -> np.ndarray:
        return self.counts[:, 0] / np.maximum(self.counts[:, 1], 1)


def labels_to_planetr(labels: np.ndarray, non_planar_in: int = 0) -> tuple[np.ndarray, list[int], int]:
    """Relabel ids (ascending) to 0..K-1 and non-planar to max(20, K); returns (seg, ids, non_planar)."""
    labels = np.asarray(labels)
    ids = [int(i) for i in np.unique(labels) if i != non_planar_in]
    non_planar = max(20, len(ids))
    lut = {i: k for k, i in enumerate(ids)}
    seg = np.full(labels.shape, non_planar, np.int64)
    for i, k in lut.items():
        seg[labels == i] = k
    return seg, ids, non_planar


def _count(seg: np.ndarray, non_planar: int) -> int:
    u = np.unique(seg)
    return len(u) - int(non_planar in u)


def _one_hot(seg: np.ndarray, k: int) -> np.ndarray:
    return (seg.reshape(1, -1) == np.arange(k).reshape(-1, 1)).astype(np.float64)


def plane_recall_depth(
    pred_seg: np.ndarray, gt_seg: np.ndarray, pred_depth: np.ndarray, gt_depth: np.ndarray,
    pred_plane_num: int, *, threshold: float = 0.5, indoor: bool = True, non_planar: int = 20,
) -> PlaneRecall:  # fmt: skip
    if not (pred_seg.shape == gt_seg.shape == pred_depth.shape == gt_depth.shape):
        raise ValueError("segmentations and depths must share one shape")
    thresholds = DEPTH_THRESHOLDS_INDOOR if indoor else DEPTH_THRESHOLDS_OUTDOOR
    K = _count(gt_seg, non_planar)
    G = _one_hot(gt_seg, K)  # [K, HW]
    P = _one_hot(pred_seg, pred_plane_num)  # [N, HW]
    diff = np.abs(np.asarray(gt_depth, np.float64) - np.asarray(pred_depth, np.float64)).reshape(-1)
    inter = G @ P.T  # [K, N]
    with np.errstate(invalid="ignore", divide="ignore"):
        plane_diff = np.where(inter > 0, (G * diff) @ P.T / np.maximum(inter, 1e-12), 1.0)
    area_g, area_p = G.sum(1), P.sum(1)
    union = area_g[:, None] + area_p[None, :] - inter
    iou = inter / np.maximum(union, 1e-4)
    match = iou > threshold
    min_diff = np.where(match, plane_diff, 1e6).min(1) if pred_plane_num else np.full(K, 1e6)
    n_pred = int((area_p > 0).sum())
    pix, counts = [], []
    total = max(area_g.sum(), 1e-12)
    for t in thresholds:
        covered = (inter * (plane_diff <= t) * match).sum(1)
        pix.append(float(np.minimum(covered, area_g).sum() / total))
        counts.append((int((min_diff <= t).sum()), K, n_pred))
    return PlaneRecall(np.asarray(thresholds), np.asarray(pix), np.asarray(counts, np.float64))


def _iou_davis(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(a, b).sum() / union)


def _recall_params(
    seg: np.ndarray, gt_seg: np.ndarray, param: np.ndarray, gt_param: np.ndarray, threshold: float,
    non_planar: int, thresholds: np.ndarray, error: str,
) -> PlaneRecall:  # fmt: skip
    if seg.shape != gt_seg.shape:
        raise ValueError("segmentations must share one shape")
    n_pred = _count(seg, non_planar)
    n_gt = _count(gt_seg, non_planar)
    param = np.asarray(param, np.float64).reshape(-1, 3)
    gt_param = np.asarray(gt_param, np.float64).reshape(-1, 3)
    if len(param) < n_pred or len(gt_param) < n_gt:
        raise ValueError("need one parameter vector per plane label")
    recalled = np.zeros((n_gt, len(thresholds)))
    pixels = np.zeros((n_gt, len(thresholds)))
    area = 0.0
    for i in range(n_gt):
        g = gt_seg == i
        area += float(g.sum())
        for j in range(n_pred):
            p = seg == j
            if _iou_davis(g, p) > threshold:
                a, b = gt_param[i], param[j]
                if error == "normal":
                    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
                    err = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
                else:
                    err = abs(1.0 / np.linalg.norm(a) - 1.0 / np.linalg.norm(b)) * 1000.0
                hit = (err < thresholds).astype(np.float64)
                recalled[i] = hit
                pixels[i] = hit * float(np.logical_and(g, p).sum())
                break
    counts = np.zeros((len(thresholds), 3))
    counts[:, 0] = recalled.sum(0)
    counts[:, 1] = n_gt
    counts[:, 2] = n_pred
    return PlaneRecall(np.asarray(thresholds), pixels.sum(0) / max(area, 1e-12), counts)


def plane_recall_normal(
    seg: np.ndarray, gt_seg: np.ndarray, param: np.ndarray, gt_param: np.ndarray, *, threshold: float = 0.5,
    non_planar: int = 20,
) -> PlaneRecall:  # fmt: skip
    return _recall_params(
        seg, gt_seg, param, gt_param, threshold, non_planar, NORMAL_THRESHOLDS_DEG, "normal"
    )


def plane_recall_offset(
    seg: np.ndarray, gt_seg: np.ndarray, param: np.ndarray, gt_param: np.ndarray, *, threshold: float = 0.5,
    non_planar: int = 20,
) -> PlaneRecall:  # fmt: skip
    return _recall_params(seg, gt_seg, param, gt_param, threshold, non_planar, OFFSET_THRESHOLDS_MM, "offset")


def params_n_over_d(normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Plane parameters in the n/d convention (|p| = 1/offset) from unit normals and offsets (metres)."""
    return np.asarray(normals, np.float64) / np.asarray(offsets, np.float64).reshape(-1, 1)
