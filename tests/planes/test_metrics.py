"""Evaluation metrics on hand-computed examples."""

from __future__ import annotations

import numpy as np
import pytest

from plana3r_core.metrics import (
    chamfer_fscore,
    depth_metrics,
    evaluate_masks,
    labels_to_masks,
    labels_to_planetr,
    plane_recall_depth,
    plane_recall_normal,
    plane_recall_offset,
    relative_pose_error,
    sample_rectangles,
    segmentation_metrics,
    summarize_pose,
)
from plana3r_core.metrics.plane_recall import params_n_over_d
from plana3r_core.metrics.pointcloud import depth_points


def test_depth_metrics_hand_computed():
    gt = np.array([2.0, 5.0, 0.0, 3.0])  # third pixel: no ground truth
    pred = np.array([2.0, 4.0, 1.0, 0.0])  # fourth pixel: no prediction
    m = depth_metrics(pred, gt)
    assert m.n_valid == 2 and m.coverage == pytest.approx(2 / 3)
    assert m.abs_rel == pytest.approx(0.1)  # (0 + 1/5) / 2
    assert m.sq_rel == pytest.approx(0.1)  # (0 + 1/5) / 2
    assert m.rmse == pytest.approx(np.sqrt(0.5))
    assert m.log10 == pytest.approx(abs(np.log10(0.8)) / 2)
    assert m.rmse_log == pytest.approx(np.sqrt(np.log(0.8) ** 2 / 2))
    assert (m.delta1, m.delta2, m.delta3) == (0.5, 1.0, 1.0)  # ratio 1.25 is not < 1.25
    # max depth: a GT pixel beyond it is ignored
    assert depth_metrics(np.array([2.0, 4.0]), np.array([2.0, 12.0])).n_valid == 1
    # median scaling: a prediction off by a constant factor becomes exact
    s = depth_metrics(np.array([1.0, 2.5]), np.array([2.0, 5.0]), median_scale=True)
    assert s.abs_rel == pytest.approx(0.0, abs=1e-12) and s.delta1 == 1.0
    assert np.isnan(depth_metrics(np.zeros(3), np.ones(3)).abs_rel)
    with pytest.raises(ValueError):
        depth_metrics(np.zeros(3), np.zeros(4))


def test_pose_errors_hand_computed():
    a = np.deg2rad(10)
    T_pred = np.eye(4)
    T_pred[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T_pred[:3, 3] = [1.0, 0.0, 0.0]
    T_gt = np.eye(4)
    T_gt[:3, 3] = [1.0, 0.1, 0.0]
    e = relative_pose_error(T_pred, T_gt)
    assert e.rotation_deg == pytest.approx(10.0)
    assert e.translation_m == pytest.approx(0.1)
    assert e.translation_angle_deg == pytest.approx(np.degrees(np.arctan(0.1)))
    s = summarize_pose([e, relative_pose_error(T_gt, T_gt), relative_pose_error(T_gt, T_gt)])
    assert s.n == 3 and s.rotation_median_deg == pytest.approx(0.0, abs=1e-6)
    assert s.rotation_mean_deg == pytest.approx(10 / 3)
    assert s.rotation_acc[5.0] == pytest.approx(2 / 3) and s.rotation_acc[15.0] == 1.0
    assert s.translation_acc[0.1] == pytest.approx(2 / 3)  # 0.1 is not < 0.1
    with pytest.raises(ValueError):
        summarize_pose([])


def test_chamfer_fscore_hand_computed():
    pred = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    gt = np.array([[0.0, 0, 0], [0.0, 0, 0.2]])
    r = chamfer_fscore(pred, gt, taus=(0.05, 0.25))
    assert r.accuracy_m == pytest.approx(0.5) and r.completeness_m == pytest.approx(0.1)
    assert r.chamfer_m == pytest.approx(0.3)
    assert r.precision[0.05] == 0.5 and r.recall[0.05] == 0.5 and r.fscore[0.05] == pytest.approx(0.5)
    assert r.recall[0.25] == 1.0 and r.fscore[0.25] == pytest.approx(2 / 3)


def test_rectangle_sampling_and_depth_points():
    centers = np.array([[0.0, 0, 2], [5.0, 0, 2]])
    R = np.stack([np.eye(3)] * 2)
    radii = np.array([[1.0, 1.0], [0.5, 0.5]])  # areas 4 and 1
    pts = sample_rectangles(centers, R, radii, 20000, seed=1)
    assert np.allclose(pts[:, 2], 2.0)
    first = pts[:, 0] < 2.5
    assert first.mean() == pytest.approx(0.8, abs=0.02)
    assert np.abs(pts[first, :2]).max() <= 1.0 and np.abs(pts[~first, 0] - 5).max() <= 0.5
    np.testing.assert_array_equal(pts, sample_rectangles(centers, R, radii, 20000, seed=1))  # seeded
    K = np.array([[10.0, 0, 1], [0, 10.0, 1], [0, 0, 1]])
    depth = np.array([[0.0, 2.0], [0.0, 0.0]])
    T = np.eye(4)
    T[0, 3] = 1.0
    np.testing.assert_allclose(depth_points(depth, K, T), [[1.0, -0.2, 2.0]])


def test_segmentation_metrics_hand_computed():
    gt = np.array([[1, 1, 2, 2]])
    pred = np.array([[1, 1, 1, 2]])
    m = segmentation_metrics(pred, gt)
    assert m["RI"] == pytest.approx(0.5)  # 3 of the 6 pixel pairs agree
    h_p = -(0.75 * np.log2(0.75) + 0.25 * np.log2(0.25))
    mi = 0.5 * np.log2(0.5 / 0.375) + 0.25 * np.log2(0.25 / 0.375) + 0.25 * np.log2(2)
    assert m["VOI"] == pytest.approx(1 + h_p - 2 * mi)
    assert m["VOI"] == pytest.approx(1.188722, abs=1e-6)
    assert m["SC"] == pytest.approx(0.5 * ((2 / 3 * 2 + 0.5 * 2) / 4 + (2 / 3 * 3 + 0.5 * 1) / 4))
    # identical segmentations are perfect
    same = segmentation_metrics(gt, gt)
    assert same["RI"] == pytest.approx(1.0) and same["VOI"] == pytest.approx(0.0, abs=1e-12)
    assert same["SC"] == pytest.approx(1.0)
    # pixels outside every GT plane do not count
    gt2 = np.array([[1, 1, 2, 2, 0, 0]])
    pred2 = np.array([[1, 1, 1, 2, 3, 1]])
    assert segmentation_metrics(pred2, gt2)["RI"] == pytest.approx(0.5)
    masks = labels_to_masks(np.array([[0, 3], [5, 3]]))
    assert masks.shape == (2, 2, 2) and masks[0].sum() == 2
    ri, voi, sc = evaluate_masks(masks, masks)
    assert ri == pytest.approx(1.0)


def _recall_case():
    gt_seg = np.array([[0, 0, 1], [0, 0, 1]])
    pred_seg = np.array([[0, 0, 0], [0, 20, 1]])
    return gt_seg, pred_seg


def test_plane_recall_depth_hand_computed():
    gt_seg, pred_seg = _recall_case()
    gt_depth = np.full((2, 3), 2.0)
    pred_depth = gt_depth.copy()
    pred_depth[0, 1] = 2.1
    pred_depth[1, 2] = 2.5
    r = plane_recall_depth(pred_seg, gt_seg, pred_depth, gt_depth, pred_plane_num=2)
    assert len(r.thresholds) == 13 and r.thresholds[-1] == pytest.approx(0.6)
    # GT plane 0 matches pred 0 (IoU 3/5, mean depth diff 0.1/3); GT plane 1 has no IoU > 0.5 match
    assert r.pixel_recall[0] == 0.0 and np.allclose(r.pixel_recall[1:], 0.5)
    np.testing.assert_array_equal(r.counts[0], [0, 2, 2])
    np.testing.assert_array_equal(r.counts[1:], np.tile([1, 2, 2], (12, 1)))
    np.testing.assert_allclose(r.plane_recall[1:], 0.5)


def test_plane_recall_normal_and_offset_hand_computed():
    gt_seg, pred_seg = _recall_case()
    gt_param = params_n_over_d(np.array([[0, 0, -1.0], [1, 0, 0]]), np.array([2.0, 1.0]))
    a = np.deg2rad(11)
    n0 = np.array([np.sin(a), 0, -np.cos(a)])
    param = params_n_over_d(np.stack([n0, [0, 1.0, 0]]), np.array([2.11, 1.0]))
    rn = plane_recall_normal(pred_seg, gt_seg, param, gt_param)
    # 11° error: recalled from the 12.5° threshold on (index 5)
    np.testing.assert_array_equal(rn.counts[:, 0], [0] * 5 + [1] * 8)
    assert (rn.counts[:, 1] == 2).all() and (rn.counts[:, 2] == 2).all()
    np.testing.assert_allclose(rn.pixel_recall, [0] * 5 + [0.5] * 8)
    ro = plane_recall_offset(pred_seg, gt_seg, param, gt_param)
    # |2 - 2.11| = 110 mm: recalled from 125 mm on (index 5)
    np.testing.assert_array_equal(ro.counts[:, 0], [0] * 5 + [1] * 8)
    np.testing.assert_allclose(ro.pixel_recall, [0] * 5 + [0.5] * 8)


def test_labels_to_planetr():
    seg, ids, non_planar = labels_to_planetr(np.array([[0, 7], [3, 7]]))
    assert ids == [3, 7] and non_planar == 20
    np.testing.assert_array_equal(seg, [[20, 1], [0, 1]])


def test_chamfer_of_synthetic_planes_against_their_own_depth(planes_recon):
    """Planes sampled vs the views' plane depth back-projected: the same surfaces, so F(5 cm) ~ 1."""
    from plana3r_core.metrics.pointcloud import gt_points, reconstruction_points

    pred = reconstruction_points(planes_recon, 20000)
    views = planes_recon.views
    gt = gt_points([v.plane_depth for v in views], [v.K for v in views], [v.T_1_from_k for v in views])
    r = chamfer_fscore(pred, gt)
    # GT covers only what the cameras see, the planes extend beyond: precision < 1, recall ~ 1
    assert r.recall[0.05] > 0.99 and r.completeness_m < 0.02
    assert 0.2 < r.precision[0.05] < 1.0
    # moving the ground truth 0.2 m away breaks both
    far = chamfer_fscore(pred, gt + [0, 0, 0.2])
    assert far.recall[0.05] < r.recall[0.05] and far.completeness_m > r.completeness_m
