"""Per-view segmentation from the merged planes (reference renderer, small synthetic views)."""

from __future__ import annotations

import numpy as np
import pytest
from planes_fixtures import K, room_reconstruction

from plana3r_core.options import ReconstructOptions
from plana3r_core.planes import palette
from plana3r_core.planes.segment import blend_percent, min_mask_pixels, overlay, plane_maps
from plana3r_core.planes.stage import build_planes


def test_build_planes_fills_planes_labels_and_maps(planes_run):
    recon, stages = planes_run
    assert len(recon.planes) == 3
    assert recon.primitive_plane.shape == (len(recon.primitives),)
    assert stages[0] == ("merge", 0.0) and ("merge", 1.0) in stages
    assert [s for s in stages if s[0] == "segment"][-1] == ("segment", 1.0)
    assert {"merge", "segment"} <= set(recon.timings_ms)
    for view in recon.views:
        assert view.labels.dtype == np.uint16 and view.labels.shape == (view.height, view.width)
        assert set(np.unique(view.labels)) == {0, 1, 2, 3}
        for plane in recon.planes:
            assert plane.pixel_counts[view.index] == int((view.labels == plane.id).sum())


def test_labels_match_the_geometry_of_view_1(planes_recon):
    view = planes_recon.views[0]
    floor = next(p for p in planes_recon.planes if p.normal[1] < -0.9)
    back = next(p for p in planes_recon.planes if p.normal[2] < -0.9)
    left = next(p for p in planes_recon.planes if p.normal[0] > 0.9)
    # pixel rays from K: (u - 64)/100, (v - 48)/100.  Back wall z = 5 spans x in [-2, 2], y in [-1.2, 1.2]:
    assert view.labels[48, 70] == back.id and view.labels[30, 100] == back.id
    # floor y = 1.2, z in [2, 5]: row 90 -> y/z = 0.42 -> z = 2.86
    assert view.labels[90, 64] == floor.id
    # left wall x = -2, z in [2, 5]: column 5 -> x/z = -0.59 -> z = 3.4, row 48 (y = 0)
    assert view.labels[48, 5] == left.id
    # above the back wall's top edge (y = -1.2 at z = 5 -> row 24) nothing is planar
    assert view.labels[5, 64] == 0


def test_plane_depth_and_normals_are_analytic(planes_recon):
    view = planes_recon.views[0]
    back = next(p for p in planes_recon.planes if p.normal[2] < -0.9)
    m = view.labels == back.id
    v, u = np.nonzero(m)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=float)], 1)
    expected = -back.offset / (rays @ back.normal)
    np.testing.assert_allclose(view.plane_depth[m], expected, rtol=1e-5)
    assert np.abs(view.plane_depth[m] - 5.0).max() < 0.08
    np.testing.assert_allclose(view.plane_normal[m], np.broadcast_to(back.normal, (m.sum(), 3)), atol=1e-6)
    # view 2 sees the same plane: its depth satisfies the plane equation after moving into camera 1
    v2 = planes_recon.views[1]
    m2 = v2.labels == back.id
    vv, uu = np.nonzero(m2)
    X2 = (
        np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones(len(uu))], 1)
        * v2.plane_depth[m2][:, None]
    )
    X1 = X2 @ v2.T_1_from_k[:3, :3].T + v2.T_1_from_k[:3, 3]
    assert np.abs(back.distance(X1)).max() < 1e-4


def test_min_mask_size_unlabels_small_segments():
    recon = room_reconstruction()
    # the left wall covers ~1500 px of the 96x128 view 1; scaled threshold 2000 px at this size removes it
    thr = int(2000 * 512 * 384 / (96 * 128))
    build_planes(recon, ReconstructOptions(min_mask_px=thr), backend="reference")
    assert min_mask_pixels(thr, 96, 128) == 2000
    left = next(p for p in recon.planes if p.normal[0] > 0.9)
    assert left.pixel_counts[0] == 0 and not (recon.views[0].labels == left.id).any()
    # its pixels still have depth (its plane), just no label
    assert (recon.views[0].plane_depth[:, :10] > 0).mean() > 0.5


def test_overlay_blends_only_planar_pixels():
    img = np.full((2, 2, 3), 100, np.uint8)
    labels = np.array([[0, 1], [2, 0]], np.uint16)
    out = overlay(img, labels)
    np.testing.assert_array_equal(out[0, 0], [100, 100, 100])
    c1 = np.array(palette.colour(1), float)
    np.testing.assert_array_equal(out[0, 1], np.round(0.7 * c1 + 0.3 * 100).astype(np.uint8))
    with pytest.raises(ValueError):
        overlay(img, labels[:1])


@pytest.mark.parametrize("wa", [0, 30, 50, 70, 99, 100])
def test_blend_rounds_half_up_exactly_for_every_value_pair(wa):
    # every (a, b) pair of uint8 values, in a long array (vectorised body) and a short one (scalar tail)
    a, b = (x.astype(np.uint8) for x in np.meshgrid(np.arange(256), np.arange(256), indexing="ij"))
    a3, b3 = np.repeat(a[..., None], 3, -1), np.repeat(b[..., None], 3, -1)
    expected = (wa * a3.astype(np.int32) + (100 - wa) * b3.astype(np.int32) + 50) // 100
    np.testing.assert_array_equal(blend_percent(a3, b3, wa), expected)
    np.testing.assert_array_equal(blend_percent(a3[:1, :5], b3[:1, :5], wa), expected[:1, :5])
    with pytest.raises(ValueError):
        blend_percent(a3, b3, 101)


def test_plane_maps_hand_computed():
    # plane z = 2 (normal -z, offset 2) seen by a camera moved 0.5 m back: depth 2.5 everywhere
    params = np.array([[0.0, 0.0, -1.0, 2.0]])
    T = np.eye(4)
    T[2, 3] = -0.5
    pid = np.array([[0, -1], [0, 0]])
    depth, normal = plane_maps(pid, params, np.array([[10.0, 0, 0.5], [0, 10.0, 0.5], [0, 0, 1]]), T)
    np.testing.assert_allclose(depth, [[2.5, 0], [2.5, 2.5]])
    np.testing.assert_allclose(normal[0, 0], [0, 0, -1])
    assert (normal[0, 1] == 0).all()


def test_labels_do_not_depend_on_primitive_order(planes_recon):
    import torch

    recon = room_reconstruction()
    perm = torch.randperm(len(recon.primitives), generator=torch.Generator().manual_seed(7))
    recon.primitives = recon.primitives.select(perm)
    build_planes(recon, ReconstructOptions(min_mask_px=100), backend="reference")
    for a, b in zip(planes_recon.views, recon.views, strict=True):
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_allclose(a.plane_depth, b.plane_depth, atol=1e-5)
    assert [p.pixel_counts for p in recon.planes] == [p.pixel_counts for p in planes_recon.planes]
