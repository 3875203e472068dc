"""The Plana3R training objective (reference §3), on plain tensors.

Terms (weights are `LossWeights`; defaults are the published ones):

* patch losses, both grid levels, every view: depth L1 × 20 (= weight_plane_depth 2 × 10) + TV of the
  high-grid depths × 2; normal L1 × 5 + (1 − cos) × 5 against GT normals sampled at the cell pixels
  (s·i, s·j);
* render losses (after warm-up), every view, averaged over the three renders (HPPA-selected, all-low,
  all-high): normal L1 + (1 − cos) × 1, depth L1 × 2, TV(0.5) of the rendered depth × 2;
* pose: translation MSE × 10, raw-quaternion MSE × 10, 1 − cos(t_pred, t_gt) × 1, averaged over pairs;
* log-depth terms of the patch depths (both grids, every view with valid GT; added for real sensor depth,
  issue 17): the scale-invariant log error (Eigen et al. 2014, λ = 0.85) × `depth_si` and the mean absolute
  log error × `depth_log`.  The first asks for the right shape whatever the scale, the second for the metric
  scale itself; unlike the L1 in metres, both weigh near and far pixels alike.

Every per-view term is averaged over the 2·B views exactly once.  This fixes the published accumulation,
which added the *running sums* of the render-normal losses inside the per-view loop (so earlier views were
counted again for each later one, reference §3.2 / §8.2 item 7).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from plana3r_core.geometry import rotmat_to_quat


@dataclass(frozen=True)
class LossWeights:
    patch_depth: float = 20.0
    patch_depth_tv: float = 2.0  # TV weight 1 on the high-grid depth map, × 2
    patch_normal_l1: float = 5.0
    patch_normal_cos: float = 5.0
    render_depth: float = 2.0
    render_tv: float = 2.0
    render_tv_inner: float = 0.5  # tv_loss weight inside the render term
    render_normal_l1: float = 1.0
    render_normal_cos: float = 1.0
    pose_trans: float = 10.0
    pose_rot: float = 10.0
    pose_rte: float = 1.0
    fov: float = 5.0
    depth_si: float = 10.0
    depth_log: float = 10.0
    depth_si_lambda: float = 0.85
    max_depth: float = 10.0


def _valid_depth(gt: Tensor, max_depth: float) -> Tensor:
    return (gt > 0) & (gt <= max_depth) & torch.isfinite(gt)


def metric_depth_loss(
    pred: Tensor, gt: Tensor, mask: Tensor | None = None, max_depth: float = 10.0
) -> Tensor:
    """Mean |pred − gt| over pixels with 0 < gt ≤ max_depth (and mask); 0 when nothing is valid."""
    valid = _valid_depth(gt, max_depth)
    if mask is not None:
        valid = valid & mask
    if not bool(valid.any()):
        return pred.sum() * 0
    return (pred - gt).abs()[valid].mean()


def log_depth_losses(pred: Tensor, gt: Tensor, max_depth: float = 10.0, lam: float = 0.85
                     ) -> tuple[Tensor, Tensor]:  # fmt: skip
    """(scale-invariant log error, mean |log pred − log gt|) of one view's depth map, on pixels with
    0 < gt ≤ max_depth; 0, 0 when nothing is valid.  si = sqrt(mean(g²) − λ·mean(g)²), g = log pred − log gt:
    with λ = 1 a global scale error costs nothing, so the second term carries the scale."""
    valid = _valid_depth(gt, max_depth)
    if not bool(valid.any()):
        zero = pred.sum() * 0
        return zero, zero
    g = torch.log(pred[valid].clamp_min(1e-3)) - torch.log(gt[valid])
    si = torch.sqrt((g.pow(2).mean() - lam * g.mean().pow(2)).clamp_min(1e-8))
    return si, g.abs().mean()


def normal_loss(pred: Tensor, gt: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """(L1, 1 − cos) between L2-normalised normals [..., 3], averaged over pixels where gt ≠ 0 (and mask)."""
    valid = gt.abs().sum(-1) > 0
    if mask is not None:
        valid = valid & mask
    if not bool(valid.any()):
        zero = pred.sum() * 0
        return zero, zero
    p = torch.nn.functional.normalize(pred[valid], dim=-1)
    g = torch.nn.functional.normalize(gt[valid], dim=-1)
    l1 = (p - g).abs().sum(-1).mean()
    cos = (1 - (p * g).sum(-1)).mean()
    return l1, cos


def tv_loss(x: Tensor, weight: float = 0.5) -> Tensor:
    """weight · (mean|∂x/∂u| + mean|∂x/∂v|) / 2 of a map [..., h, w] (mean over everything)."""
    dx = (x[..., :, 1:] - x[..., :, :-1]).abs().mean()
    dy = (x[..., 1:, :] - x[..., :-1, :]).abs().mean()
    return weight * (dx + dy) / 2


def sample_grid(depth: Tensor, normal: Tensor, h: int, w: int, stride: int) -> tuple[Tensor, Tensor]:
    """GT at the cell pixels (stride·i, stride·j) — the rays the primitive centres use (reference §2.5).

    depth [B, H, W], normal [B, 3, H, W] → depth [B, h, w], normal [B, h, w, 3].
    """
    d = depth[:, : h * stride : stride, : w * stride : stride]
    n = normal[:, :, : h * stride : stride, : w * stride : stride].permute(0, 2, 3, 1)
    if d.shape[-2:] != (h, w):
        raise ValueError(f"GT maps {tuple(depth.shape[-2:])} too small for a {h}x{w} grid of stride {stride}")
    return d, n


def patch_losses(
    pred_depth: dict[str, Tensor],
    pred_normal: dict[str, Tensor],
    gt_depth: dict[str, Tensor],
    gt_normal: dict[str, Tensor],
    w: LossWeights,
) -> dict[str, Tensor]:
    """Per-view primitive losses averaged over views.  Dicts keyed "low"/"high": depth [V, h, w],
    normal [V, h, w, 3] (camera frame of each view)."""
    V = pred_depth["low"].shape[0]
    depth_l1 = pred_depth["low"].sum() * 0
    depth_tv = depth_l1.clone()
    n_l1 = depth_l1.clone()
    n_cos = depth_l1.clone()
    si_sum = depth_l1.clone()
    log_sum = depth_l1.clone()
    for v in range(V):
        for level in ("low", "high"):
            depth_l1 = depth_l1 + metric_depth_loss(
                pred_depth[level][v], gt_depth[level][v], max_depth=w.max_depth
            )
            pd, gd = pred_depth[level][v], gt_depth[level][v]
            si, lg = log_depth_losses(pd, gd, w.max_depth, w.depth_si_lambda)
            si_sum = si_sum + si
            log_sum = log_sum + lg
            l1, cos = normal_loss(pred_normal[level][v], gt_normal[level][v])
            n_l1 = n_l1 + l1
            n_cos = n_cos + cos
        depth_tv = depth_tv + tv_loss(pred_depth["high"][v], weight=1.0)
    return {
        "patch_depth": depth_l1 / V,
        "patch_depth_tv": depth_tv / V,
        "patch_normal_l1": n_l1 / V,
        "patch_normal_cos": n_cos / V,
        "depth_si": si_sum / V,
        "depth_log": log_sum / V,
    }


def render_losses(
    renders: list[dict[str, Tensor]], gt_depth: Tensor, gt_normal: Tensor, w: LossWeights
) -> dict[str, Tensor]:
    """Losses of rendered maps against GT, averaged over renders and views.

    renders: one dict per render set, each with depth [V, H, W], alpha [V, H, W], normal [V, 3, H, W];
    gt_depth [V, H, W], gt_normal [V, 3, H, W].
    """
    if not renders:
        raise ValueError("render_losses needs at least one render")
    V = gt_depth.shape[0]
    zero = renders[0]["depth"].sum() * 0
    out = {"render_depth": zero, "render_tv": zero, "render_normal_l1": zero, "render_normal_cos": zero}
    for r in renders:
        # unbind, not r[...][v]: the backward of each index would allocate and zero a whole [V, ...] tensor
        # (24 of them per step: ~20% of a rendering training step on CPU); unbind's backward stacks once
        views = zip(r["depth"].unbind(0), r["alpha"].unbind(0), r["normal"].unbind(0), strict=True)
        for v, (depth, alpha, normal) in enumerate(views):
            mask = (alpha > 1e-5) & (gt_normal[v].abs().sum(0) > 0)
            out["render_depth"] = out["render_depth"] + metric_depth_loss(
                depth, gt_depth[v], mask, w.max_depth
            )
            out["render_tv"] = out["render_tv"] + tv_loss(depth, weight=w.render_tv_inner)
            l1, cos = normal_loss(
                normal.permute(1, 2, 0), gt_normal[v].permute(1, 2, 0), mask & (gt_depth[v] > 0)
            )
            out["render_normal_l1"] = out["render_normal_l1"] + l1
            out["render_normal_cos"] = out["render_normal_cos"] + cos
    n = len(renders) * V
    return {k: v / n for k, v in out.items()}


def pose_losses(quat_raw: Tensor, t_pred: Tensor, T_1_from_2: Tensor) -> dict[str, Tensor]:
    """Pose terms averaged over the valid pairs.  quat_raw [B, 4] (w, x, y, z; unnormalised head output),
    t_pred [B, 3], T_1_from_2 [B, 4, 4] GT camera-2 → camera-1."""
    t_gt = T_1_from_2[:, :3, 3].to(t_pred)
    q_gt = rotmat_to_quat(T_1_from_2[:, :3, :3].to(quat_raw))  # unit, w >= 0 (robust near 180°)
    trans = ((t_pred - t_gt) ** 2).mean(-1)
    rot = ((quat_raw - q_gt) ** 2).mean(-1)
    rte = 1 - torch.nn.functional.cosine_similarity(t_pred, t_gt, dim=-1, eps=1e-8)
    ok = torch.isfinite(trans) & torch.isfinite(rot) & torch.isfinite(rte)
    if not bool(ok.any()):
        zero = quat_raw.sum() * 0
        return {"pose_trans": zero, "pose_rot": zero, "pose_rte": zero}
    return {"pose_trans": trans[ok].mean(), "pose_rot": rot[ok].mean(), "pose_rte": rte[ok].mean()}


def weighted_total(terms: dict[str, Tensor], w: LossWeights) -> Tensor:
    """Σ weight · term over the terms present (NaN/inf terms count as 0, as in the published code)."""
    total = None
    for name, value in terms.items():
        weight = getattr(w, name)
        v = torch.nan_to_num(value, nan=0.0, posinf=0.0, neginf=0.0) * weight
        total = v if total is None else total + v
    if total is None:
        raise ValueError("no loss terms")
    return total
