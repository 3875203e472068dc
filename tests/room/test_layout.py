"""The floor plan (room/layout.py) of synthetic rooms of known size, seen by tilted cameras.

The rooms are the generator's (doors and windows in the walls) and one hand-built room whose walls meet at
77-107 degrees; the planes come from primitives on the true surfaces through the product's merge
(room_fixtures.py), with the true gravity and the test's own kind rule.  Every number is compared with the
room's known size.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from layout_rooms import (
    centred_ring,
    door_jambs,
    intrinsics,
    pair_cameras,
    polygon_room,
    reconstruct_room,
    ring_cameras,
    room,
)

from plana3r_core.room.layout import plane_dimensions, room_layout

SEEDS = (3, 11)


def _true_length(wall, scene) -> float:
    """The generator's room: a wall facing +-x has length Ly, one facing +-y has length Lx."""
    Lx, Ly, _ = scene.room
    return Ly if abs(wall.normal[0]) > abs(wall.normal[1]) else Lx


@pytest.fixture(scope="module", params=SEEDS)
def ring(request):
    scene = room(request.param)
    return reconstruct_room(scene, ring_cameras(scene))


def test_eight_views_every_wall_end_to_end_within_2_percent_and_corners_within_2_deg(ring):
    plan = room_layout(ring.recon)
    Lx, Ly, _ = ring.scene.room
    closed = [w for w in plan.walls if w.closed]
    assert len(closed) >= 4 and plan.enclosed is not None and len(plan.enclosed) == 4
    for w in closed[:4]:  # the four room walls are the largest
        truth = _true_length(w, ring.scene)
        assert abs(w.length_m - truth) <= 0.02 * truth, (w.id, w.length_m, truth)
        assert abs(w.length_m - truth) <= 0.01, (w.id, w.length_m, truth)  # a recess does not move a wall
    outline = [c for c in plan.corners if any(tuple(c.point) == tuple(p) for p in plan.enclosed)]
    assert len(outline) == 4
    for c in outline:
        assert abs(c.angle_deg - 90.0) <= 2.0, c
        assert c.gap_m <= 0.6
    assert plan.floor_area_m2 == pytest.approx(Lx * Ly, rel=0.02)
    assert plan.floor_seen_m2 <= plan.floor_area_m2 * 1.01  # the 1 cm raster of the union along its edge
    assert plan.floor_seen_m2 >= 0.8 * Lx * Ly  # the cameras see most of the floor (not under themselves)


def test_two_views_far_wall_end_to_end_within_2_percent():
    scene = room(SEEDS[0])
    run = reconstruct_room(scene, pair_cameras(scene))
    plan = room_layout(run.recon)
    Lx, _, _ = scene.room
    far = [w for w in plan.walls if w.closed and abs(w.normal[1]) > 0.9 and w.length_m > 1.0]
    assert len(far) == 1, [(w.id, w.length_m, w.closed) for w in plan.walls]
    assert far[0].length_m == pytest.approx(Lx, rel=0.02)
    for cid in far[0].corners:
        assert abs(plan.corners[cid - 1].angle_deg - 90.0) <= 2.0
    assert plan.enclosed is None  # two views looking one way do not close the room
    assert 0 < plan.floor_seen_m2 < 0.9 * scene.room[0] * scene.room[1]


def test_walls_at_non_right_angles_keep_their_angles():
    P = np.array([(0.0, 0.0), (4.2, 0.0), (3.4, 3.6), (0.3, 3.0)])
    run = reconstruct_room(polygon_room(P), centred_ring((2.0, 1.6)))
    plan = room_layout(run.recon)
    edges = np.roll(P, -1, 0) - P
    true_len = np.linalg.norm(edges, axis=1)
    true_ang = []
    for k in range(4):  # interior angle at corner k (between edge k-1 reversed and edge k)
        a, b = -edges[k - 1], edges[k]
        true_ang.append(math.degrees(math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))))
    assert sorted(round(a) for a in true_ang) == [77, 84, 92, 107]
    assert len(plan.walls) == 4 and all(w.closed for w in plan.walls)
    np.testing.assert_allclose(sorted(w.length_m for w in plan.walls), sorted(true_len), rtol=0.02)
    np.testing.assert_allclose(sorted(c.angle_deg for c in plan.corners), sorted(true_ang), atol=2.0)
    x, y = P[:, 0], P[:, 1]
    area = 0.5 * abs(x @ np.roll(y, -1) - y @ np.roll(x, -1))
    assert plan.enclosed_area_m2 == pytest.approx(area, rel=0.02)


def test_plane_dimensions_of_the_room_walls_and_floor(ring):
    """Width and height in the gravity frame: no instance of a room wall is wider than the wall (up to the
    pixel footprints that reach past the corner: +5 %); the floor instance is as long and deep as the room
    plus at most a door recess's floor (the same plane, up to 0.35 m) and those footprints."""
    dims = plane_dimensions(ring.recon)
    plan = room_layout(ring.recon)
    Lx, Ly, Hc = ring.scene.room
    for w in [w for w in plan.walls if w.closed][:4]:
        d = dims[w.plane_ids[0]]
        assert d.kind == "wall" and d.orientation == "vertical" and d.depth_m is None
        truth = _true_length(w, ring.scene)
        width = max(dims[i].width_m for i in w.plane_ids)
        assert 0.5 * truth <= width <= 1.05 * truth
        assert 1.0 < d.height_m <= Hc * 1.02  # the cameras look down: the walls are not seen to the top
    floor = dims[plan.floor_plane_ids[0]]
    assert floor.kind == "floor" and floor.orientation == "horizontal"
    assert floor.height_m < 0.01
    assert max(Lx, Ly) - 0.05 <= floor.width_m <= max(Lx, Ly) + 0.45
    assert min(Lx, Ly) - 0.05 <= floor.depth_m <= min(Lx, Ly) + 0.45


def test_cameras_on_the_plan_at_their_true_heights(ring):
    plan = room_layout(ring.recon)
    T1 = ring.T_world_from_cam[0]
    for cam, T in zip(plan.cameras, ring.T_world_from_cam, strict=True):
        assert cam.height_above_floor_m == pytest.approx(T[2, 3], abs=0.01)
        np.testing.assert_allclose(cam.position[:2], T[:2, 3] - T1[:2, 3], atol=0.01)
        fwd = T[:3, 2]
        assert cam.heading_deg == pytest.approx(math.degrees(math.atan2(fwd[1], fwd[0])), abs=0.5)


def _plane_point(run, px: np.ndarray, outward: np.ndarray) -> np.ndarray:
    """What the page's measure tool does at a pixel of view 1: the plane drawn there (here: the primitive of
    the pixel one step away from the door, on the wall), the pixel's ray cut with it (camera 1, metres)."""
    prims = run.recon.primitives
    u, v = np.round(px + outward).astype(int)
    sel = np.flatnonzero(
        (prims.view.numpy() == 0) & (prims.cell[:, 0].numpy() == v) & (prims.cell[:, 1].numpy() == u)
    )
    plane_id = int(run.recon.primitive_plane[sel[0]])
    plane = next(p for p in run.recon.planes if p.id == plane_id)
    assert plane.kind == "wall"
    d = np.linalg.solve(run.K, [px[0], px[1], 1.0])
    return d * (-plane.offset / float(plane.normal @ d))


def test_known_distance_across_a_door_scales_the_plan_as_the_true_baseline_does():
    """A reconstruction 25 % too large (as the network's scale can be): the door's width measured across its
    jambs on view 1 (the measure tool's ray-plane cut) and the pair's baseline each give the scale factor;
    either way the far wall's length and the floor seen come out within 2 % of the truth."""
    scene = room(6)
    cams = pair_cameras(scene)
    jambs = door_jambs(scene, cams[0], intrinsics())
    assert jambs is not None
    _, (p, q), width = jambs
    run = reconstruct_room(scene, cams, scale=1.25)
    plan = room_layout(run.recon)
    away = (p - q) / np.linalg.norm(p - q)
    measured = float(np.linalg.norm(_plane_point(run, p, away) - _plane_point(run, q, -away)))
    by_door = width / measured
    by_baseline = float(np.linalg.norm(cams[1][:3, 3] - cams[0][:3, 3])) / float(
        np.linalg.norm(run.recon.views[1].T_1_from_k[:3, 3])
    )
    assert by_baseline == pytest.approx(1 / 1.25, rel=1e-6)
    assert by_door == pytest.approx(by_baseline, rel=0.02)
    Lx, _, _ = scene.room
    far = [w for w in plan.walls if w.closed and abs(w.normal[1]) > 0.9 and w.length_m > 1.0]
    assert len(far) == 1
    for factor in (by_door, by_baseline):
        assert far[0].length_m * factor == pytest.approx(Lx, rel=0.02)
    assert far[0].length_m == pytest.approx(1.25 * Lx, rel=0.02)  # unscaled, the plan is 25 % too large
