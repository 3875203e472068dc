"""Plane merging: known answers on synthetic primitive sets, order independence, refit, dropping."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from bench import scenes
from plana3r_core.options import MergeOptions
from plana3r_core.planes import palette
from plana3r_core.planes.merge import merge_primitives
from plana3r_core.primitives import Primitives


def _partition(prims: Primitives, ids: np.ndarray) -> set[frozenset[tuple[int, ...]]]:
    """The merge result as a set of member sets, members named by (view, level, row, col)."""
    keys = torch.cat([prims.view[:, None], prims.level[:, None], prims.cell], 1).numpy()
    out: dict[int, set] = {}
    for k, i in zip(keys, ids, strict=True):
        out.setdefault(int(i), set()).add(tuple(int(x) for x in k))
    return {frozenset(v) for i, v in out.items() if i > 0}


def test_room_corner_gives_three_instances_in_any_order():
    prims = scenes.room_scene((8, 6), views=2, offset_m=0.01, tilt_deg=3.0, seed=1)
    ref = merge_primitives(prims)
    assert len(ref.planes) == 3
    normals = np.array([p.normal for p in ref.planes])
    expected = {(0, -1, 0): 1.2, (1, 0, 0): 2.0, (0, 0, -1): 5.0}
    for n, off in expected.items():
        k = int(np.argmax(normals @ np.array(n, float)))
        assert np.degrees(np.arccos(min(1.0, normals[k] @ np.array(n, float)))) < 2.0
        assert ref.planes[k].offset == pytest.approx(off, abs=0.02)
    # largest first: floor 12 m², back wall 9.6 m², left wall 7.2 m²
    assert [round(p.area_m2, 1) for p in ref.planes] == pytest.approx([12.0, 9.6, 7.2], abs=0.15)
    part = _partition(prims, ref.primitive_plane)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        perm = torch.randperm(len(prims), generator=gen)
        shuffled = prims.select(perm)
        res = merge_primitives(shuffled)
        assert _partition(shuffled, res.primitive_plane) == part
        # same ids, same planes (up to float summation order)
        for a, b in zip(ref.planes, res.planes, strict=True):
            assert a.id == b.id and a.colour == b.colour
            np.testing.assert_allclose(a.normal, b.normal, atol=1e-9)
            assert a.offset == pytest.approx(b.offset, abs=1e-9)
            assert a.area_m2 == pytest.approx(b.area_m2, rel=1e-6)


def test_one_plane_split_into_20_primitives_is_one_instance():
    patch = scenes.Patch(center=(0.3, -0.2, 3.0), u=(1, 0, 0), v=(0, -1, 0), width=2.0, height=1.0)
    parts = scenes.tile_patch(patch, 5, 4)
    scenes.perturb(parts, np.random.default_rng(3), offset_m=0.005, tilt_deg=2.0)
    prims = scenes.to_primitives([parts])
    assert len(prims) == 20
    res = merge_primitives(prims)
    assert len(res.planes) == 1
    plane = res.planes[0]
    assert (res.primitive_plane == 1).all()
    assert sorted(plane.members.tolist()) == list(range(20))
    assert np.degrees(np.arccos(plane.normal @ np.array([0, 0, -1.0]))) < 1.5
    assert plane.offset == pytest.approx(3.0, abs=0.01)
    assert plane.area_m2 == pytest.approx(2.0, rel=0.03)
    assert plane.colour == palette.colour(1)
    # the boundary polygon is (close to) the 2 m x 1 m outline, lying in the plane
    assert np.abs(plane.distance(plane.boundary)).max() < 1e-9
    b = plane.boundary
    assert np.ptp(b[:, 0]) == pytest.approx(2.0, abs=0.05) and np.ptp(b[:, 1]) == pytest.approx(1.0, abs=0.05)


def test_area_weighted_refit_and_flattening():
    # two coplanar-ish rectangles side by side: a big one tilted 0°, a small one tilted 10° about x
    big = scenes.tile_patch(scenes.Patch((0, 0, 2.0), (1, 0, 0), (0, -1, 0), 1.0, 1.0), 1, 1)
    small = scenes.tile_patch(scenes.Patch((0.75, 0, 2.0), (1, 0, 0), (0, -1, 0), 0.5, 0.5), 1, 1, cell0=1)
    ang = np.deg2rad(10)
    Rx = np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
    small["R"] = Rx @ small["R"]
    prims = scenes.to_primitives([big, small], dtype=torch.float64)
    res = merge_primitives(prims)
    assert len(res.planes) == 1
    n_big, n_small = prims.normals.numpy()
    expected = 1.0 * n_big + 0.25 * n_small
    expected /= np.linalg.norm(expected)
    np.testing.assert_allclose(res.planes[0].normal, expected, atol=1e-9)
    # flattened primitives all have the instance normal and centres on the plane
    np.testing.assert_allclose(res.flattened.normals.numpy(), np.stack([expected] * 2), atol=1e-9)
    assert np.abs(res.planes[0].distance(res.flattened.centers.numpy())).max() < 1e-9
    np.testing.assert_allclose(res.plane_params[:, :3], np.stack([expected] * 2), atol=1e-9)


def test_parallel_offset_planes_and_opposite_normals_stay_apart():
    floor = scenes.tile_patch(scenes.Patch((0, 1.2, 3), (1, 0, 0), (0, 0, 1), 2, 2), 4, 4)
    step = scenes.tile_patch(scenes.Patch((0, 1.0, 3), (1, 0, 0), (0, 0, 1), 1, 1), 2, 2, cell0=10)  # +20 cm
    back = scenes.tile_patch(scenes.Patch((0, 1.0, 3), (-1, 0, 0), (0, 0, 1), 1, 1), 2, 2, cell0=20)  # flip
    res = merge_primitives(scenes.to_primitives([floor, step, back]))
    assert len(res.planes) == 3
    assert len(set(res.primitive_plane.tolist())) == 3


def test_fine_pass_thresholds_follow_options():
    # two adjacent 20 cm patches whose normals differ by 20°: linked (< 25°, centres 7 cm off-plane)
    # with the published thresholds, not with 10°
    a = scenes.tile_patch(scenes.Patch((0, 0, 3), (1, 0, 0), (0, -1, 0), 0.2, 0.2), 1, 1)
    b = scenes.tile_patch(scenes.Patch((0.2, 0, 3), (1, 0, 0), (0, -1, 0), 0.2, 0.2), 1, 1, cell0=1)
    ang = np.deg2rad(20)
    b["R"] = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]]) @ b["R"]
    prims = scenes.to_primitives([a, b])
    assert len(merge_primitives(prims, MergeOptions()).planes) == 1
    strict = MergeOptions(normal_angle_deg=10, fine_normal_angle_deg=10)
    assert len(merge_primitives(prims, strict).planes) == 2


def test_tiny_instances_are_dropped():
    wall = scenes.tile_patch(scenes.Patch((0, 0, 3), (1, 0, 0), (0, -1, 0), 2, 2), 4, 4)
    speck = scenes.tile_patch(scenes.Patch((0, 0, 1.0), (0, 0, 1), (0, -1, 0), 0.05, 0.05), 1, 1, cell0=9)
    prims = scenes.to_primitives([wall, speck])
    res = merge_primitives(prims, MergeOptions(min_area_m2=0.01))
    assert len(res.planes) == 1
    assert res.primitive_plane[-1] == 0 and (res.primitive_plane[:-1] == 1).all()
    # an unassigned primitive keeps its own geometry and plane
    np.testing.assert_allclose(res.flattened.centers[-1].numpy(), prims.centers[-1].numpy())
    np.testing.assert_allclose(res.plane_params[-1, :3], prims.normals[-1].numpy(), atol=1e-6)
    assert len(merge_primitives(prims, MergeOptions(min_area_m2=0.0)).planes) == 2


def test_empty_and_bad_input():
    res = merge_primitives(Primitives.empty())
    assert res.planes == [] and res.primitive_plane.shape == (0,)
    prims = scenes.room_scene((2, 2))
    prims.centers[0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        merge_primitives(prims)


def test_palette_is_fixed_and_distinct():
    assert palette.colour(0) == (0, 0, 0)
    table = palette.lookup_table(500)
    assert tuple(table[7]) == palette.colour(7) == palette.BASE[6]
    assert len({tuple(c) for c in table[1:200]}) == 199  # no repeats among the first 199 ids
    np.testing.assert_array_equal(palette.colours(np.array([[0, 3], [30, 1]])), table[[[0, 3], [30, 1]]])
    with pytest.raises(ValueError):
        palette.colour(-1)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 120))
def test_random_primitives_merge_is_well_formed_and_order_free(seed, n):
    rng = np.random.default_rng(seed)
    R = torch.as_tensor(rng.normal(size=(n, 4)))
    prims = Primitives(
        centers=torch.as_tensor(rng.uniform(-1, 1, (n, 3)) + [0, 0, 3]),
        quats=R / R.norm(dim=1, keepdim=True),
        radii=torch.as_tensor(rng.uniform(0, 0.4, (n, 2)) * (rng.uniform(size=(n, 1)) > 0.1)),  # some zero
        view=torch.as_tensor(rng.integers(0, 2, n)),
        cell=torch.as_tensor(np.stack([np.arange(n), np.zeros(n, int)], 1)),
        level=torch.zeros(n, dtype=torch.long),
    )
    res = merge_primitives(prims)
    ids = res.primitive_plane
    assert ids.shape == (n,) and ids.min() >= 0
    assert sorted(set(ids[ids > 0].tolist())) == list(range(1, len(res.planes) + 1))
    areas = [p.area_m2 for p in res.planes]
    assert areas == sorted(areas, reverse=True) and all(a >= 0.01 for a in areas)
    for p in res.planes:
        assert abs(np.linalg.norm(p.normal) - 1) < 1e-9 and (ids[p.members] == p.id).all()
    perm = torch.as_tensor(rng.permutation(n))
    res2 = merge_primitives(prims.select(perm))
    assert _partition(prims.select(perm), res2.primitive_plane) == _partition(prims, ids)


def test_hopelessly_overlapping_primitives_fail_cleanly(monkeypatch):
    import plana3r_core.planes.merge as merge_mod

    monkeypatch.setattr(merge_mod, "MAX_CANDIDATE_PAIRS", 1000)
    n = 200  # 200 coincident 2 m rectangles: 19 900 candidate pairs
    parts = scenes.tile_patch(scenes.Patch((0, 0, 3), (1, 0, 0), (0, -1, 0), 2, 2), 1, 1)
    parts = {k: np.repeat(v, n, 0) for k, v in parts.items()}
    parts["cell"][:, 0] = np.arange(n)
    with pytest.raises(ValueError, match="overlap too much"):
        merge_primitives(scenes.to_primitives([parts]))


def _square(center, angle_deg, side, cell0=0):
    """One square primitive facing -z at `center`, turned by angle_deg about its normal."""
    a = np.deg2rad(angle_deg)
    u = (np.cos(a), -np.sin(a), 0.0)
    v = (-np.sin(a), -np.cos(a), 0.0)  # u × v = (0, 0, -1)
    return scenes.tile_patch(scenes.Patch(center, u, v, side, side), 1, 1, cell0=cell0)


def test_union_area_of_rotated_overlapping_rectangles():
    # a 1 m square and a copy turned 45° about the shared centre: the union is the regular octagon-star,
    # area = 2·1 − overlap, overlap = the regular octagon of inradius 0.5: 8·0.5²·tan(22.5°)
    prims = scenes.to_primitives([_square((0, 0, 3), 0, 1.0), _square((0, 0, 3), 45, 1.0, cell0=1)])
    res = merge_primitives(prims, MergeOptions(min_area_m2=0.0))
    assert len(res.planes) == 1
    octagon = 8 * 0.25 * np.tan(np.pi / 8)
    assert res.planes[0].area_m2 == pytest.approx(2 - octagon, rel=0.01)
    # two disjoint-but-adjacent squares count twice, a duplicate does not add area
    two = scenes.to_primitives([_square((0, 0, 3), 10, 0.5), _square((0.52, 0, 3), 10, 0.5, cell0=1)])
    dup = scenes.to_primitives([_square((0, 0, 3), 10, 0.5), _square((0, 0, 3), 10, 0.5, cell0=1)])
    assert merge_primitives(two).planes[0].area_m2 == pytest.approx(0.5, rel=0.02)
    assert merge_primitives(dup).planes[0].area_m2 == pytest.approx(0.25, rel=0.02)


def test_union_rasterisation_in_chunks_gives_the_same_areas(monkeypatch):
    import plana3r_core.planes.merge as merge_mod

    prims = scenes.room_scene((8, 6), views=2, offset_m=0.01, tilt_deg=3.0, seed=1)
    ref = merge_primitives(prims)
    monkeypatch.setattr(merge_mod, "_RASTER_CHUNK", 1000)  # every group in its own batch
    monkeypatch.setattr(merge_mod, "_RASTER_SPANS", 100)  # and its members' spans in several
    res = merge_primitives(prims)
    assert [p.area_m2 for p in res.planes] == [p.area_m2 for p in ref.planes]
    for a, b in zip(ref.planes, res.planes, strict=True):
        np.testing.assert_array_equal(a.boundary, b.boundary)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 400), st.floats(0, 3))
def test_components_match_scipy(seed, n, density):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from plana3r_core.planes.merge import _components, _relabel

    rng = np.random.default_rng(seed)
    edges = rng.integers(0, n, (int(density * n), 2))
    ours = _components(n, edges[:, 0], edges[:, 1])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    ref = connected_components(graph, directed=False)[1]
    np.testing.assert_array_equal(_relabel(ours)[0], _relabel(ref)[0])
    # every label is the smallest node of its component
    assert (ours <= np.arange(n)).all() and (ours[ours] == ours).all()
    # a long path in random order (many hooking rounds) is one component
    perm = rng.permutation(n)
    assert (_components(n, perm[:-1], perm[1:]) == 0).all()


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.3, 1.0, 30.0]), st.floats(5, 90))
def test_adjacency_shortcut_equals_the_full_test(seed, scale, max_tilt_deg):
    # near-coplanar and tilted rectangles at several scales: the distance shortcut must never change a
    # decision of the separating-axis test
    from plana3r_core.planes.merge import ADJACENCY_GAP_M, _adjacent, _candidate_pairs, _geometry, _touches

    rng = np.random.default_rng(seed)
    n = 300
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    half = np.deg2rad(rng.uniform(0, max_tilt_deg, n)) / 2
    q = np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axis], 1)
    prims = Primitives(
        centers=torch.as_tensor(rng.uniform(-1, 1, (n, 3)) * scale + [0, 0, 3 * scale]),
        quats=torch.as_tensor(q),
        radii=torch.as_tensor(rng.uniform(0, 0.2, (n, 2)) * scale * (rng.uniform(size=(n, 1)) > 0.05)),
        view=torch.zeros(n, dtype=torch.long),
        cell=torch.as_tensor(np.stack([np.arange(n), np.zeros(n, int)], 1)),
        level=torch.zeros(n, dtype=torch.long),
    )
    g = _geometry(prims)
    i, j, d2 = _candidate_pairs(g, ADJACENCY_GAP_M)
    nrm = g.f32.n  # [3, P] float32 normals
    ncos = nrm[0][i] * nrm[0][j] + nrm[1][i] * nrm[1][j] + nrm[2][i] * nrm[2][j]
    off_plane = 0.1 * scale
    fast = _adjacent(g, i, j, ncos, d2, ADJACENCY_GAP_M, off_plane)
    np.testing.assert_array_equal(fast, _touches(g, i, j, ADJACENCY_GAP_M, off_plane))
    assert fast.any() and not fast.all()  # both outcomes occur


def test_floor_pieces_merge_into_one_instance_marked_floor():
    from plana3r_core.planes.merge import floor_members

    # two floor pieces 1.4 m below camera 1 with a 0.4 m gap (not adjacent: two instances without the floor),
    # one of them 4 cm off, a low table top 0.7 m below and a wall
    up = dict(u=(1, 0, 0), v=(0, 0, 1))  # u × v = (0, -1, 0): facing up, to the camera
    a = scenes.tile_patch(scenes.Patch(center=(-1.0, 1.4, 3.0), width=1.2, height=1.5, **up), 3, 3)
    b = scenes.tile_patch(scenes.Patch(center=(0.8, 1.44, 3.0), width=1.2, height=1.5, **up), 3, 3, cell0=9)
    table = scenes.tile_patch(
        scenes.Patch(center=(0.8, 0.7, 2.0), width=0.6, height=0.4, **up), 1, 1, cell0=18
    )
    wall = scenes.tile_patch(scenes.Patch(center=(0.0, 0.2, 5.0), u=(1, 0, 0), v=(0, -1, 0), width=3.0,
                                          height=2.0), 2, 2, cell0=19)  # fmt: skip
    prims = scenes.to_primitives([a, b, table, wall])
    on = floor_members(prims, np.array([0.0, -1.0, 0.0]), 1.4)
    assert on[:18].all() and not on[18:].any()
    before = merge_primitives(prims)
    assert len({int(x) for x in before.primitive_plane[:18]}) == 2 and not any(p.floor for p in before.planes)
    after = merge_primitives(prims, floor=on)
    ids = {int(x) for x in after.primitive_plane[:18]}
    assert len(ids) == 1 and ids != {0}
    floor = [p for p in after.planes if p.floor]
    assert len(floor) == 1 and floor[0].id in ids and len(floor[0].members) == 18
    assert after.primitive_plane[18] not in ids and after.primitive_plane[19] not in ids
    assert len(after.planes) == len(before.planes) - 1
