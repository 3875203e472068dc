"""N-view bundle adjustment (twoview.bundle): tracks, pycolmap's BA, one metric scale, the fall-backs."""

from __future__ import annotations

import numpy as np
import pytest

from plana3r_core.metrics import relative_pose_error
from plana3r_core.twoview import SOURCE_MATCHES, SOURCE_NETWORK, PairGeometry
from plana3r_core.twoview.bundle import (
    MIN_TRACKS,
    STATUS_ADJUSTED,
    STATUS_CHAINED,
    PairTracks,
    build_tracks,
    bundle_adjust,
    pair_tracks,
)
from plana3r_core.twoview.scale import DepthMap

W, H = 320, 240
K = np.array([[260.0, 0, 159.5], [0, 260.0, 119.5], [0, 0, 1]])


def _rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(deg)
    S = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * S + (1 - np.cos(a)) * S @ S


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _scene(n_views=4, n_points=600, seed=0, noise_px=0.3):
    """Points on a box room seen by n cameras sliding sideways (T_1_from_k), their pixels, depth maps."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-2, 2, n_points), rng.uniform(-1.5, 1.5, n_points), rng.uniform(3.0, 5.0, n_points)]
    T = [_pose(_rot([0, 1, 0], -3.0 * k), [0.25 * k, 0.02 * k, 0.05 * k]) for k in range(n_views)]
    px, vis = [], []
    for Tk in T:
        Xc = (X - Tk[:3, 3]) @ Tk[:3, :3]  # camera k coordinates
        uv = Xc @ K.T
        uv = uv[:, :2] / uv[:, 2:3]
        vis.append((uv[:, 0] > 0) & (uv[:, 0] < W - 1) & (uv[:, 1] > 0) & (uv[:, 1] < H - 1) & (Xc[:, 2] > 0))
        px.append(uv + rng.normal(0, noise_px, uv.shape))
    depths = []
    for Tk in T:  # the network's depth: the true depth of a plane at each pixel is not needed, only at the
        d = np.zeros((H, W))  # points: splat each point's true depth into its pixel
        Xc = (X - Tk[:3, 3]) @ Tk[:3, :3]
        uv = Xc @ K.T
        u, v = np.rint(uv[:, 0] / uv[:, 2]).astype(int), np.rint(uv[:, 1] / uv[:, 2]).astype(int)
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        d[v[ok], u[ok]] = Xc[ok, 2]
        depths.append(d)
    return X, T, px, vis, depths


def _geos(X, T, px, vis, source=SOURCE_MATCHES, scale_err=None):
    """Adjacent pairs' PairGeometry as estimate_pair gives them (metric points in camera a)."""
    geos = []
    for a in range(len(T) - 1):
        b = a + 1
        m = vis[a] & vis[b]
        T_ab = np.linalg.inv(T[a]) @ T[b]
        s = 1.0 if scale_err is None else scale_err[a]
        T_ab[:3, 3] *= s
        Xa = ((X[m] - T[a][:3, 3]) @ T[a][:3, :3]) * s
        geos.append(PairGeometry(T_ab, source, "test", points_1=Xa, pixels_1=px[a][m], pixels_2=px[b][m]))
    return geos


def _chain(geos):
    out = [np.eye(4)]
    for g in geos:
        out.append(out[-1] @ g.T_1_from_2)
    return out


def _run(geos, chain, depths, n):
    return bundle_adjust([(i, i + 1) for i in range(n - 1)], geos, chain, [K] * n, [(W, H)] * n,
                         [DepthMap(d, np.eye(3)) for d in depths])  # fmt: skip


def test_tracks_link_the_same_keypoint_across_pairs() -> None:
    X, T, px, vis, _ = _scene()
    geos = _geos(X, T, px, vis)
    pts, why = pair_tracks([(i, i + 1) for i in range(3)], geos)
    assert why is None
    tracks = build_tracks(pts, _chain(geos))
    lengths = np.bincount([len(t.views) for t in tracks])
    full = vis[0] & vis[1] & vis[2] & vis[3]
    assert full.sum() > 200  # points seen by all 4 views are one track each
    assert len(tracks) == int((vis[0] & vis[1] | vis[1] & vis[2] | vis[2] & vis[3]).sum())
    assert lengths[4] == int(full.sum())
    for t in tracks:  # views in order; the start point is the mean of its pairs' points (exact here)
        assert np.all(np.diff(t.views) > 0)
    first = {tuple(px[0][i]): i for i in np.nonzero(vis[0])[0]}  # each point by its view-0 pixel
    for t in (t for t in tracks if t.views[0] == 0):
        i = first[tuple(t.pixels[0])]
        np.testing.assert_allclose(t.start, X[i], atol=1e-9)  # its own point, not another one
        for v, uv in zip(t.views, t.pixels, strict=True):
            np.testing.assert_array_equal(uv, px[v][i])  # the same keypoint in every view
    assert sum(t.views[0] == 0 and len(t.views) == 4 for t in tracks) == int(full.sum())


def test_bundle_adjustment_removes_an_injected_scale_drift_and_keeps_true_poses() -> None:
    X, T, px, vis, depths = _scene()
    # every pair's metric scale off differently (as per-pair network scales are): the chain drifts
    geos = _geos(X, T, px, vis, scale_err=[1.0, 1.3, 1.25])
    chain = _chain(geos)
    rng = np.random.default_rng(1)
    for k in (2, 3):  # and a rotation error on the chained poses
        chain[k] = chain[k] @ _pose(_rot(rng.normal(size=3), 1.5), [0, 0, 0])
    before = [relative_pose_error(c, t) for c, t in zip(chain, T, strict=True)]
    sol = _run(geos, chain, depths, 4)
    assert sol.status == STATUS_ADJUSTED, sol.reason
    after = [relative_pose_error(c, t) for c, t in zip(sol.T_1_from, T, strict=True)]
    np.testing.assert_allclose(sol.T_1_from[0], np.eye(4), atol=1e-9)  # camera 1 is the gauge
    for k in (2, 3):
        assert before[k].rotation_deg > 1.0 and before[k].translation_m > 0.05
        assert after[k].rotation_deg < 0.15, after[k]
        assert after[k].translation_m < 0.02 * np.linalg.norm(T[k][:3, 3]) + 0.005, after[k]
    assert after[1].rotation_deg < 0.15 and after[1].translation_m < 0.01
    assert 0.9 < sol.scale_confidence <= 1.0 and sol.scale_points > 1000
    assert all(0 < e < 1.0 for e in sol.reprojection_error_px) and sol.final_error_px < sol.initial_error_px
    seen = (vis[0] & vis[1], vis[1] & (vis[0] | vis[2]), vis[2] & (vis[1] | vis[3]), vis[2] & vis[3])
    assert sol.track_count == [int(v.sum()) for v in seen]
    s = sol.summary()
    assert s["status"] == "adjusted" and s["tracks"] == sol.tracks


def test_one_metric_scale_from_the_network_depth() -> None:
    X, T, px, vis, depths = _scene(n_views=3)
    geos = _geos(X, T, px, vis, scale_err=[0.5, 0.5])  # the pairs agree on a scale that is half the truth
    sol = _run(geos, _chain(geos), depths, 3)
    assert sol.status == STATUS_ADJUSTED
    assert sol.scale == pytest.approx(2.0, rel=0.02)
    np.testing.assert_allclose(sol.T_1_from[2][:3, 3], T[2][:3, 3], atol=0.01)


def test_falls_back_to_the_chain() -> None:
    X, T, px, vis, depths = _scene()
    geos = _geos(X, T, px, vis)
    geos[1] = PairGeometry(geos[1].T_1_from_2, SOURCE_NETWORK, "no matches")
    sol = _run(geos, _chain(geos), depths, 4)
    assert sol.status == STATUS_CHAINED and "(1, 2)" in sol.reason and sol.T_1_from is None
    few = _geos(X, T, px, vis)
    for g in few:  # too few tracks
        g.points_1, g.pixels_1, g.pixels_2 = g.points_1[:5], g.pixels_1[:5], g.pixels_2[:5]
    sol = _run(few, _chain(few), depths, 4)
    assert sol.status == STATUS_CHAINED and f"< {MIN_TRACKS}" in sol.reason
    empty = _geos(X, T, px, vis)
    empty[0].points_1 = None
    assert "no triangulated" in _run(empty, _chain(empty), depths, 4).reason


def test_a_weak_link_is_matched_as_a_skip_pair_or_kept_chained() -> None:
    X, T, px, vis, depths = _scene(n_views=3)
    half = np.arange(len(X)) % 2 == 0  # pair (0, 1) and pair (1, 2) see disjoint points: no 3-view tracks
    geos = _geos(X, T, px, [vis[0] & half, vis[1], vis[2] & ~half], scale_err=[1.0, 1.4])
    chain = _chain(geos)
    sol = _run(geos, chain, depths, 3)
    assert sol.status == STATUS_CHAINED and "tracks over views 0, 1, 2" in sol.reason

    def skip(a, c):  # the skip pair (0, 2): its matches share view 0's and view 2's keypoints
        m = vis[a] & vis[c]
        return PairTracks(a, c, px[a][m], px[c][m], (X[m] - T[a][:3, 3]) @ T[a][:3, :3])

    sol = bundle_adjust([(0, 1), (1, 2)], geos, chain, [K] * 3, [(W, H)] * 3,
                        [DepthMap(d, np.eye(3)) for d in depths], skip)  # fmt: skip
    assert sol.status == STATUS_ADJUSTED and "1 skip pairs" in sol.reason, sol.reason
    assert relative_pose_error(sol.T_1_from[2], T[2]).translation_m < 0.01  # the 1.4 scale error is gone
