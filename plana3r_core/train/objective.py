"""The full training objective on a model output + a batch (reference §3, double-counting fixed).

Batch keys (see `plana3r_core.data.synthetic.generate_pair`, collated): rgb [B,2,3,H,W], depth [B,2,H,W],
normal [B,2,3,H,W], K [B,2,3,3], T_1_from_2 [B,4,4].
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from plana3r_core.geometry import invert_pose, quat_normalize
from plana3r_core.model.hppa import grid_primitives
from plana3r_core.primitives import LEVEL_HIGH, LEVEL_LOW
from plana3r_core.train.losses import (
    LossWeights,
    patch_losses,
    pose_losses,
    render_losses,
    sample_grid,
    weighted_total,
)


@dataclass(frozen=True)
class RenderLossConfig:
    """Which samples get the (expensive) render losses."""

    enabled: bool = True
    max_samples: int | None = None  # render only the first n samples of a batch (None = all)
    backend: str | None = None  # render_primitives backend (None = compiled)
    sets: tuple[str, ...] = ("hppa", "low", "high")


def patch_targets(batch: dict[str, Tensor], h: int, w: int, stride_low: int, stride_high: int):
    """GT depth/normal of both views at both grids, views stacked [2B, ...] (view 1 of all samples first)."""
    depth = torch.cat([batch["depth"][:, 0], batch["depth"][:, 1]])
    normal = torch.cat([batch["normal"][:, 0], batch["normal"][:, 1]])
    d_lo, n_lo = sample_grid(depth, normal, h, w, stride_low)
    d_hi, n_hi = sample_grid(depth, normal, 2 * h, 2 * w, stride_high)
    return {"low": d_lo, "high": d_hi}, {"low": n_lo, "high": n_hi}


def _render_view(prims_centers, prims_quats, prims_radii, K, T_cam_from_pair, H, W, backend):
    from plana3r_core.render import render_primitives

    out = render_primitives(
        prims_centers, quat_normalize(prims_quats), prims_radii, K, T_cam_from_pair, H, W, backend=backend
    )
    return out.depth, out.alpha, out.normal


def rendered_maps(
    out: dict, batch: dict[str, Tensor], cfg: RenderLossConfig
) -> tuple[list[dict], Tensor, Tensor]:
    """Render the HPPA-selected, all-low and all-high sets of each view into its own camera (GT pose for
    view 2).

    Returns (renders: one dict per set with depth/alpha/normal [V', H, W], gt depth [V', H, W], gt normal
    [V', 3, H, W]) for the V' = 2·n rendered views.
    """
    B = batch["rgb"].shape[0]
    H, W = batch["rgb"].shape[-2:]
    n = B if cfg.max_samples is None else min(B, cfg.max_samples)
    T_gt = batch["T_1_from_2"]
    maps: dict[str, dict[str, list[Tensor]]] = {s: {"depth": [], "alpha": [], "normal": []} for s in cfg.sets}
    gt_d, gt_n = [], []
    for v in range(2):
        view = out["views"][v]
        for b in range(n):
            c2w = torch.eye(4, dtype=T_gt.dtype, device=T_gt.device) if v == 0 else T_gt[b]
            T_cam = invert_pose(c2w).to(view["low"]["center"])
            K = batch["K"][b, v].to(view["low"]["center"])
            for s in cfg.sets:
                if s == "hppa":
                    p = view["primitives"][b]
                else:
                    g = view[s]
                    p = grid_primitives(
                        g["center"][b],
                        g["quat"][b],
                        g["radii"][b],
                        LEVEL_LOW if s == "low" else LEVEL_HIGH,
                        v,
                    )
                d, a, nrm = _render_view(p.centers, p.quats, p.radii, K, T_cam, H, W, cfg.backend)
                maps[s]["depth"].append(d)
                maps[s]["alpha"].append(a)
                maps[s]["normal"].append(nrm)
            gt_d.append(batch["depth"][b, v])
            gt_n.append(batch["normal"][b, v])
    renders = [{k: torch.stack(x) for k, x in maps[s].items()} for s in cfg.sets]
    return renders, torch.stack(gt_d), torch.stack(gt_n)


def scale_aligned(
    batch: dict[str, Tensor], pred_low: Tensor, gt_low: Tensor, which: Tensor
) -> dict[str, Tensor]:
    """`batch` with the GT of the samples `which` [B] (bool) brought to the prediction's scale: per pair one
    factor s = median(pred / GT) over the valid low-grid cells of both views (no gradient), applied to the GT
    depth of both views and to the GT translation, so that every depth and pose term of those samples asks
    for the shape and the motion direction but not the metric scale.  pred_low, gt_low: [2B, h, w], view 1 of
    all samples first (`patch_targets`)."""
    B = batch["depth"].shape[0]
    scale = torch.ones(B, dtype=batch["depth"].dtype, device=batch["depth"].device)
    with torch.no_grad():
        for b in torch.nonzero(which)[:, 0].tolist():
            p = torch.cat([pred_low[b].reshape(-1), pred_low[B + b].reshape(-1)]).float()
            g = torch.cat([gt_low[b].reshape(-1), gt_low[B + b].reshape(-1)]).float()
            ok = (g > 0) & torch.isfinite(g) & (p > 0)
            if int(ok.sum()) >= 8:
                scale[b] = (p[ok] / g[ok]).median().to(scale)
    T = batch["T_1_from_2"].clone()
    T[:, :3, 3] = T[:, :3, 3] * scale[:, None].to(T)
    return dict(batch, depth=batch["depth"] * scale[:, None, None, None], T_1_from_2=T)


def compute_objective(
    out: dict,
    batch: dict[str, Tensor],
    weights: LossWeights,
    patch_size: int,
    render: RenderLossConfig | None = None,
    scale_free: Tensor | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """(total loss, per-term values).  `render=None` or disabled = warm-up (no rasterization).
    scale_free [B] (bool): samples supervised up to scale only (`scale_aligned`)."""
    low = [out["views"][v]["low"] for v in range(2)]
    high = [out["views"][v]["high"] for v in range(2)]
    h, w = low[0]["depth"].shape[1:]
    gt_depth, gt_normal = patch_targets(batch, h, w, patch_size, patch_size // 2)
    if scale_free is not None and bool(scale_free.any()):
        pred_low = torch.cat([x["depth"] for x in low])
        batch = scale_aligned(batch, pred_low.detach(), gt_depth["low"], scale_free)
        gt_depth, gt_normal = patch_targets(batch, h, w, patch_size, patch_size // 2)
    pred_depth = {"low": torch.cat([x["depth"] for x in low]), "high": torch.cat([x["depth"] for x in high])}
    pred_normal = {
        "low": torch.cat([x["normal_cam"] for x in low]),
        "high": torch.cat([x["normal_cam"] for x in high]),
    }
    terms = patch_losses(pred_depth, pred_normal, gt_depth, gt_normal, weights)
    pose = out["pose"]
    terms.update(pose_losses(pose["quat_raw"], pose["t"], batch["T_1_from_2"]))
    if render is not None and render.enabled:
        renders, gd, gn = rendered_maps(out, batch, render)
        terms.update(render_losses(renders, gd, gn, weights))
    if "fov" in out["views"][0] and "fov_gt" in batch:
        fov = torch.stack([out["views"][v]["fov"] for v in range(2)], 1)
        terms["fov"] = (fov - batch["fov_gt"].to(fov)).abs().mean(-1).sum(-1).mean()  # Σ views, mean pairs
    return weighted_total(terms, weights), terms
