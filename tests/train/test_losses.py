"""Loss values on hand-made cases."""

from __future__ import annotations

import math

import pytest
import torch

from plana3r_core.geometry import make_pose, quat_to_rotmat
from plana3r_core.train.losses import (
    LossWeights,
    metric_depth_loss,
    normal_loss,
    patch_losses,
    pose_losses,
    render_losses,
    sample_grid,
    tv_loss,
    weighted_total,
)


def test_metric_depth_loss_masks_invalid_and_far() -> None:
    gt = torch.tensor([[1.0, 2.0], [0.0, 12.0]])
    pred = torch.tensor([[1.5, 1.0], [5.0, 5.0]])
    assert metric_depth_loss(pred, gt) == pytest.approx((0.5 + 1.0) / 2)
    mask = torch.tensor([[True, False], [True, True]])
    assert metric_depth_loss(pred, gt, mask) == pytest.approx(0.5)
    zero = metric_depth_loss(pred, torch.zeros(2, 2))
    assert zero.item() == 0.0


def test_normal_loss_values() -> None:
    gt = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]])
    pred = torch.tensor([[0.0, 0.0, -2.0], [1.0, 0.0, 0.0], [1.0, 1.0, 1.0]])  # same dir (unnormalised), 90°
    l1, cos = normal_loss(pred, gt)
    assert l1.item() == pytest.approx((0 + 2) / 2)  # |(1,0,0) − (0,0,−1)|_1 = 2; third pixel has no GT
    assert cos.item() == pytest.approx((0 + 1) / 2)


def test_tv_loss_of_ramp() -> None:
    x = torch.arange(4.0)[None, :].expand(3, 4)  # d/du = 1, d/dv = 0
    assert tv_loss(x, weight=0.5).item() == pytest.approx(0.5 * (1 + 0) / 2)


def test_sample_grid_uses_top_left_pixels() -> None:
    depth = torch.arange(32 * 48, dtype=torch.float32).reshape(1, 32, 48)
    normal = torch.zeros(1, 3, 32, 48)
    normal[:, 2] = depth
    d, n = sample_grid(depth, normal, 2, 3, 16)
    assert d[0, 1, 2].item() == depth[0, 16, 32].item()
    assert n[0, 1, 2, 2].item() == depth[0, 16, 32].item() and n.shape == (1, 2, 3, 3)
    with pytest.raises(ValueError):
        sample_grid(depth, normal, 3, 3, 16)


def test_patch_losses_zero_when_perfect_and_weighted() -> None:
    w = LossWeights()
    gd = {"low": torch.full((2, 3, 4), 2.0), "high": torch.full((2, 6, 8), 2.0)}
    gn = {k: torch.tensor([0.0, 0.0, -1.0]).expand(*v.shape, 3).clone() for k, v in gd.items()}
    terms = patch_losses(gd, gn, gd, gn, w)
    tol = {"depth_si": 1e-3}  # sqrt of a variance floored at 1e-8 (finite gradient at 0)
    assert all(v.item() == pytest.approx(0.0, abs=tol.get(k, 1e-7)) for k, v in terms.items())
    pd = {k: v + 0.5 for k, v in gd.items()}  # both levels off by 0.5 -> per view 0.5 + 0.5
    terms = patch_losses(pd, gn, gd, gn, w)
    assert terms["patch_depth"].item() == pytest.approx(1.0)
    g = math.log(2.5 / 2.0)  # the log error of every cell, both levels
    assert terms["depth_log"].item() == pytest.approx(2 * g, rel=1e-5)
    assert terms["depth_si"].item() == pytest.approx(2 * math.sqrt(1 - w.depth_si_lambda) * g, rel=1e-4)
    expected = 20.0 + w.depth_log * 2 * g + w.depth_si * 2 * math.sqrt(1 - w.depth_si_lambda) * g
    assert weighted_total(terms, w).item() == pytest.approx(expected, rel=1e-5)


def test_render_losses_each_view_counted_once() -> None:
    """The published accumulation re-added running sums of the normal terms; ours averages each view once.

    Views with render-normal errors (1 − cos) = 0, 1, 0, 0 must give 1/4 whatever their order."""
    w = LossWeights()
    V, H, W = 4, 5, 6
    gt_depth = torch.full((V, H, W), 3.0)
    gt_normal = torch.zeros(V, 3, H, W)
    gt_normal[:, 2] = -1
    normal = gt_normal.clone()
    normal[1] = 0
    normal[1, 0] = 1  # 90° off
    r = {"depth": gt_depth.clone(), "alpha": torch.ones(V, H, W), "normal": normal}
    a = render_losses([r], gt_depth, gt_normal, w)
    assert a["render_normal_cos"].item() == pytest.approx(0.25)
    perm = torch.tensor([3, 2, 1, 0])
    rb = {k: v[perm] for k, v in r.items()}
    b = render_losses([rb], gt_depth[perm], gt_normal[perm], w)
    assert b["render_normal_cos"].item() == pytest.approx(0.25)
    # averaged over renders: a second, perfect render halves it
    perfect = {"depth": gt_depth.clone(), "alpha": torch.ones(V, H, W), "normal": gt_normal.clone()}
    c = render_losses([r, perfect], gt_depth, gt_normal, w)
    assert c["render_normal_cos"].item() == pytest.approx(0.125)
    # pixels with no coverage do not count
    r2 = dict(r, alpha=torch.zeros(V, H, W))
    assert render_losses([r2], gt_depth, gt_normal, w)["render_depth"].item() == 0.0


def test_pose_losses_values() -> None:
    ang = math.radians(30)
    q = torch.tensor([[math.cos(ang / 2), 0.0, math.sin(ang / 2), 0.0]])
    T = make_pose(quat_to_rotmat(q), torch.tensor([[0.3, 0.0, 0.4]]))
    terms = pose_losses(q.clone(), torch.tensor([[0.3, 0.0, 0.4]]), T)
    assert all(v.item() == pytest.approx(0.0, abs=1e-6) for v in terms.values())
    terms = pose_losses(2 * q, torch.tensor([[-0.3, 0.0, -0.4]]), T)
    assert terms["pose_rot"].item() == pytest.approx(1 / 4, rel=1e-5)  # |q|^2 / 4 components
    assert terms["pose_trans"].item() == pytest.approx((0.36 + 0.64) / 3, rel=1e-5)
    assert terms["pose_rte"].item() == pytest.approx(2.0, rel=1e-5)
    # a non-finite pair is skipped, the other counts
    qb = torch.cat([q, torch.full((1, 4), float("nan"))])
    Tb = torch.cat([T, T])
    terms = pose_losses(qb, torch.tensor([[0.3, 0.0, 0.4], [0.0, 0.0, 0.0]]), Tb)
    assert terms["pose_rot"].item() == pytest.approx(0.0, abs=1e-6)


def test_weighted_total_ignores_nan_terms() -> None:
    w = LossWeights()
    t = weighted_total({"pose_trans": torch.tensor(1.0), "pose_rte": torch.tensor(float("nan"))}, w)
    assert t.item() == pytest.approx(10.0)
    with pytest.raises(ValueError):
        weighted_total({}, w)


def test_log_depth_losses_separate_shape_and_scale() -> None:
    from plana3r_core.train.losses import log_depth_losses

    gt = torch.rand(12, 16) * 3 + 0.5
    gt[0, :4] = 0  # invalid pixels are ignored
    si, lg = log_depth_losses(gt.clone(), gt)
    assert float(si) < 1e-3 and float(lg) == pytest.approx(0.0, abs=1e-6)
    # a pure scale error: lambda = 1 would ignore it entirely; the metric log term measures it exactly
    si1, lg1 = log_depth_losses(gt * 1.3, gt, lam=1.0)
    assert float(si1) < 1e-3 and float(lg1) == pytest.approx(math.log(1.3), rel=1e-5)
    si2, _ = log_depth_losses(gt * 1.3, gt, lam=0.85)
    assert float(si2) == pytest.approx(math.sqrt(0.15) * math.log(1.3), rel=1e-4)
    # a shape error costs the scale-invariant term
    noisy = gt * torch.exp(0.2 * torch.randn_like(gt))
    assert float(log_depth_losses(noisy, gt, lam=1.0)[0]) > 0.1
    pred = (gt * 1.3).requires_grad_()
    sum(log_depth_losses(pred, gt)).backward()
    assert torch.isfinite(pred.grad).all() and float(pred.grad.abs().sum()) > 0
    zero = log_depth_losses(gt, torch.zeros_like(gt))
    assert float(zero[0]) == 0 and float(zero[1]) == 0


def test_scale_aligned_supervision_asks_for_shape_not_scale() -> None:
    """--real-scale-free: the flagged samples' GT (depth of both views and translation) is brought to the
    prediction's median scale, so a prediction that is right up to scale costs nothing in depth, while the
    other samples keep their metric GT."""
    from plana3r_core.train.objective import scale_aligned

    B, h, w = 2, 3, 4
    gt = torch.rand(B, 2, 1, h, w) + 1.0  # [B, views, ...] as the batch holds it (H=h·1 here)
    depth = gt[:, :, 0]
    T = torch.eye(4).repeat(B, 1, 1)
    T[:, :3, 3] = torch.tensor([0.3, 0.0, 0.1])
    batch = {"depth": depth, "T_1_from_2": T}
    gt_low = torch.cat([depth[:, 0], depth[:, 1]])  # view 1 of all samples, then view 2
    pred_low = gt_low * 1.7  # right shape, scale 1.7 too large
    out = scale_aligned(batch, pred_low, gt_low, torch.tensor([True, False]))
    assert torch.allclose(out["depth"][0], depth[0] * 1.7, atol=1e-5)  # flagged: GT at the prediction's scale
    assert torch.equal(out["depth"][1], depth[1])  # metric sample unchanged
    assert torch.allclose(out["T_1_from_2"][0, :3, 3], T[0, :3, 3] * 1.7, atol=1e-6)
    assert torch.equal(out["T_1_from_2"][1], T[1])
    # invalid GT (0) is ignored by the median; the inputs are not modified in place
    depth2 = depth.clone()
    depth2[0, 0, :1] = 0
    gt2 = torch.cat([depth2[:, 0], depth2[:, 1]])
    out2 = scale_aligned({"depth": depth2, "T_1_from_2": T}, pred_low, gt2, torch.tensor([True, True]))
    assert torch.allclose(out2["depth"][0][depth2[0] > 0], depth2[0][depth2[0] > 0] * 1.7, atol=1e-5)
    assert torch.equal(batch["depth"], depth)
