"""Plane segmentation metrics RI, VOI and SC, exactly as the PlaneTR / PlaneAE evaluation (`evaluateMasks`).

With GT masks G_1..G_M and predicted masks P_1..P_N (boolean [*, H, W]):
* valid = pixels covered by some GT mask; both sets get one extra "non-planar" mask
  max(1 - Σ masks, 0), so M+1 and N+1 masks;
* n_ij = Σ G_i·P_j·valid, u_ij = Σ max(G_i, P_j)·valid, N = Σ n_ij;
* RI  = 1 - [ (Σ_j (Σ_i n_ij)² + Σ_i (Σ_j n_ij)²) / 2 - Σ n_ij² ] / (N (N - 1) / 2);
* VOI = H(G) + H(P) - 2 MI, log base 2, H = -Σ p log p with 0 log 0 = 0, p_ij = n_ij / N, and
  MI = Σ p_ij log(max(p_ij, 1e-8) / max(p_i p_j, 1e-8)) over entries with min(p_ij, p_i p_j) > 1e-8;
* SC  = ½ [ Σ_i max_j IoU_ij · max(|G_i ∩ valid|, 1e-4) / N
          + Σ_j max_i IoU_ij · max(|P_j ∩ valid|, 1e-4) / N ],   IoU_ij = n_ij / max(u_ij, 1).
Masks are binary, so u_ij = |G_i ∩ valid| + |P_j ∩ valid| - n_ij (no [M, N, H, W] temporary).
Higher RI / SC and lower VOI are better.
"""

from __future__ import annotations

import numpy as np


def labels_to_masks(labels: np.ndarray, non_planar: int = 0) -> np.ndarray:
    """[K, H, W] bool masks of the labels other than `non_planar`, in ascending label order."""
    labels = np.asarray(labels)
    ids = [i for i in np.unique(labels) if i != non_planar]
    if not ids:
        return np.zeros((0, *labels.shape), bool)
    return labels[None] == np.asarray(ids).reshape(-1, 1, 1)


def evaluate_masks(pred_masks: np.ndarray, gt_masks: np.ndarray) -> tuple[float, float, float]:
    """(RI, VOI, SC) of predicted masks [N, H, W] against GT masks [M, H, W]."""
    P = np.asarray(pred_masks).astype(bool).astype(np.float64)
    G = np.asarray(gt_masks).astype(bool).astype(np.float64)
    if P.ndim != 3 or G.ndim != 3 or P.shape[1:] != G.shape[1:]:
        raise ValueError(f"masks must be [N, H, W] and [M, H, W] of one size, got {P.shape} and {G.shape}")
    H, W = G.shape[1:]
    valid = G.max(0) if len(G) else np.zeros((H, W))
    G = np.concatenate([G, np.clip(1 - G.sum(0, keepdims=True), 0, None)], 0).reshape(len(G) + 1, -1)
    P = np.concatenate([P, np.clip(1 - P.sum(0, keepdims=True), 0, None)], 0).reshape(len(P) + 1, -1)
    v = valid.reshape(-1)
    n = (G * v) @ P.T  # [M+1, N+1]
    g_in, p_in = G @ v, P @ v
    u = g_in[:, None] + p_in[None, :] - n  # Σ max(G_i, P_j)·valid for binary masks
    N = n.sum()
    if N <= 1:
        raise ValueError("need at least two valid (GT-covered) pixels")

    ri = 1 - ((np.sum(n.sum(0) ** 2) + np.sum(n.sum(1) ** 2)) / 2 - np.sum(n**2)) / (N * (N - 1) / 2)

    p = n / N
    pi, pj = p.sum(1), p.sum(0)

    def entropy(q: np.ndarray) -> float:
        q = q[q > 0]
        return float(-(q * np.log2(q)).sum())

    outer = pi[:, None] * pj[None, :]
    sel = np.minimum(p, outer) > 1e-8
    mi = float((p[sel] * np.log2(np.maximum(p[sel], 1e-8) / np.maximum(outer[sel], 1e-8))).sum())
    voi = entropy(pi) + entropy(pj) - 2 * mi

    iou = n / np.maximum(u, 1)
    g_area = np.maximum(g_in, 1e-4)
    p_area = np.maximum(p_in, 1e-4)
    sc = 0.5 * (float((iou.max(1) * g_area).sum() / N) + float((iou.max(0) * p_area).sum() / N))
    return float(ri), float(voi), sc


def segmentation_metrics(
    pred_labels: np.ndarray, gt_labels: np.ndarray, non_planar: int = 0
) -> dict[str, float]:
    """RI / VOI / SC of two label images (`non_planar` = the label of non-planar pixels, 0 here)."""
    pred_labels, gt_labels = np.asarray(pred_labels), np.asarray(gt_labels)
    if pred_labels.shape != gt_labels.shape:
        raise ValueError(f"label images differ in shape: {pred_labels.shape} vs {gt_labels.shape}")
    ri, voi, sc = evaluate_masks(
        labels_to_masks(pred_labels, non_planar), labels_to_masks(gt_labels, non_planar)
    )
    return {"RI": ri, "VOI": voi, "SC": sc}
