"""Snapping to the room's axes (room.snap) and the plane kinds (room.kinds) on a synthetic room seen by a
tilted camera, against the truth the fixture knows (tests/room/room_fixtures.py)."""

from __future__ import annotations

import numpy as np
import pytest
from room_fixtures import Rect, reconstruction, room, scene

from plana3r_core.options import ReconstructOptions
from plana3r_core.planes.stage import build_planes
from plana3r_core.room.frame import Gravity
from plana3r_core.room.snap import snap_primitives

OPTS = ReconstructOptions(min_mask_px=0)


def _deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(np.asarray(a) @ np.asarray(b), -1.0, 1.0))))


def _planes(sc, snap: bool, axes: bool = True):
    g = sc.gravity(axes)
    prims = snap_primitives(sc.prims, g, 20.0)[0] if snap else sc.prims
    return build_planes(reconstruction(prims, g), OPTS, backend="reference")


def _instances_of(rec, sc, kind: str) -> set[int]:
    """Instance ids holding primitives of the true rectangles of `kind`."""
    want = [k for k, r in enumerate(sc.rects) if r.kind == kind]
    ids = rec.primitive_plane[np.isin(sc.source, want)]
    return {int(i) for i in ids if i > 0}


def test_tilted_camera_gives_one_floor_instance_and_straight_walls() -> None:
    sc = scene(pitch_deg=25, roll_deg=8, yaw_deg=10)
    rec = _planes(sc, snap=True)
    floors = [p for p in rec.planes if p.kind == "floor"]
    assert len(floors) == 1
    assert _instances_of(rec, sc, "floor") == {floors[0].id}  # every floor primitive in the one instance
    assert _deg(floors[0].normal, sc.up) < 1.0
    assert rec.gravity.floor_height_m == pytest.approx(1.5, abs=0.02)
    for k, rc in enumerate(sc.rects):
        if rc.kind != "wall":
            continue
        ids = np.unique(rec.primitive_plane[sc.source == k])
        assert len(ids) == 1 and ids[0] > 0, f"wall {k} is split into {ids}"
        plane = next(p for p in rec.planes if p.id == ids[0])
        assert plane.kind == "wall"
        assert _deg(plane.normal, sc.true_normal(k)) < 1.0


def test_without_snapping_the_same_room_is_not_straight() -> None:
    """The check above can fail: the same primitives merged as they are leave walls more than 1° off."""
    sc = scene(pitch_deg=25, roll_deg=8, yaw_deg=10)
    rec = _planes(sc, snap=False)
    errs = []
    for k, rc in enumerate(sc.rects):
        if rc.kind == "wall":
            ids = np.unique(rec.primitive_plane[sc.source == k])
            planes = [p for p in rec.planes if p.id in ids]
            errs.append(max(_deg(p.normal, sc.true_normal(k)) for p in planes))
    assert max(errs) > 1.0


def test_walls_are_made_vertical_without_horizontal_axes() -> None:
    sc = scene(pitch_deg=20, roll_deg=-6, yaw_deg=0)
    snapped, report = snap_primitives(sc.prims, sc.gravity(axes=False), 20.0)
    N = snapped.normals.double().numpy()
    walls = np.isin(sc.source, [k for k, r in enumerate(sc.rects) if r.kind == "wall"])
    assert np.abs(N[walls] @ sc.up).max() < 1e-5  # exactly vertical walls
    assert report.axis == 0 and report.vertical >= walls.sum()


def test_a_slanted_plane_stays_slanted() -> None:
    sc = scene(pitch_deg=25, roll_deg=8, yaw_deg=10)
    board = len(sc.rects) - 1  # the board leaning 45° on the back wall (room_fixtures.room)
    snapped, report = snap_primitives(sc.prims, sc.gravity(), 20.0)
    sel = sc.source == board
    np.testing.assert_array_equal(snapped.centers.numpy(), sc.prims.centers.numpy())  # centres kept
    N = sc.prims.normals.double().numpy()[sel]
    up = sc.up
    far = np.abs(N @ up) < np.cos(np.radians(20)) - 1e-3  # not within 20° of ±up ...
    far &= np.abs(N @ up) > np.sin(np.radians(20)) + 1e-3  # ... nor of the horizontal
    assert far.mean() > 0.9
    np.testing.assert_allclose(snapped.quats[sel][far].numpy(), sc.prims.quats[sel][far].numpy(), atol=1e-6)
    board_planes = []
    for prims in (sc.prims, snapped):
        rec = build_planes(reconstruction(prims, sc.gravity()), OPTS, backend="reference")
        ids, counts = np.unique(rec.primitive_plane[sel], return_counts=True)
        board_planes.append(next(p for p in rec.planes if p.id == ids[counts.argmax()]))
    before, after = board_planes
    assert _deg(before.normal, after.normal) < 1.0  # the same slanted plane with and without snapping
    assert 30.0 < _deg(after.normal, up) < 60.0  # neither horizontal nor vertical
    assert after.kind == "other"


def test_the_floor_is_not_the_desk() -> None:
    sc = scene(pitch_deg=30, roll_deg=5, yaw_deg=-15)
    rec = _planes(sc, snap=True)
    floor = next(p for p in rec.planes if p.kind == "floor")
    table = {int(i) for i in rec.primitive_plane[sc.source == 5]}  # the table top's instance(s)
    assert floor.id not in table
    assert rec.gravity.floor_height_m == pytest.approx(1.5, abs=0.02)  # not 0.75 (the desk)
    top = next(p for p in rec.planes if p.id in table)
    assert top.kind == "other"
    assert top.offset == pytest.approx(0.75, abs=0.05)  # the desk is 0.75 m below the camera


def test_a_desk_close_to_the_camera_with_the_floor_in_view_is_still_not_the_floor() -> None:
    """A big desk top (larger in the view than the floor's visible part) loses to the lower floor."""
    rects = room(table=False, slanted=False)
    rects.append(Rect((0.0, 1.6, 0.75), (1, 0, 0), (0, 1, 0), 1.2, 0.8, "other"))
    sc = scene(pitch_deg=35, roll_deg=0, yaw_deg=0, rects=rects)
    rec = _planes(sc, snap=True)
    floor = next(p for p in rec.planes if p.kind == "floor")
    assert _instances_of(rec, sc, "floor") == {floor.id}
    assert not np.isin(rec.primitive_plane[sc.source == len(rects) - 1], [floor.id]).any()


def test_kinds_against_the_truth() -> None:
    sc = scene(pitch_deg=20, roll_deg=4, yaw_deg=5)
    rec = _planes(sc, snap=True)
    for k, rc in enumerate(sc.rects):
        ids = np.unique(rec.primitive_plane[sc.source == k])
        kinds = {p.kind for p in rec.planes if p.id in ids}
        assert kinds == {rc.kind}, f"rectangle {k} ({rc.kind}) got {kinds}"


def test_no_gravity_snaps_nothing_and_names_no_floor() -> None:
    sc = scene()
    g = Gravity.upright("no lines")
    snapped, report = snap_primitives(sc.prims, g, 20.0)
    assert snapped is sc.prims and not report.applied and "no lines" in report.reason
    rec = build_planes(reconstruction(sc.prims, g), OPTS, backend="reference")
    assert {p.kind for p in rec.planes} == {"other"}
    assert g.floor_height_m is None


def test_the_pipeline_step_snaps_every_view_with_the_scene_gravity() -> None:
    from types import SimpleNamespace

    import torch

    from plana3r_core.pipeline import _snap, _Stages

    sc = scene(pitch_deg=25, roll_deg=8, yaw_deg=10)
    g = sc.gravity()
    half = len(sc.prims) // 2
    views = [sc.prims.select(torch.arange(half)), sc.prims.select(torch.arange(half, len(sc.prims)))]
    on = ReconstructOptions(snap={"enabled": True, "angle_deg": 20.0})
    run = SimpleNamespace(
        options=on, gravity=g, view_prims=list(views), stages=_Stages(None, torch.device("cpu"))
    )
    _snap(run)
    floor = np.isin(sc.source, [k for k, r in enumerate(sc.rects) if r.kind == "floor"])
    N = torch.cat([p.normals for p in run.view_prims]).double().numpy()
    near = np.abs(sc.prims.normals.double().numpy() @ sc.up) >= np.cos(np.radians(20))
    assert (near & floor).sum() > 0.8 * floor.sum()
    np.testing.assert_allclose(N[near & floor] @ sc.up, 1.0, atol=1e-5)
    assert g.extras["snap"]["horizontal"] == near.sum() and "snap" in run.stages.timings_ms
    run_off = SimpleNamespace(options=OPTS, gravity=g, view_prims=list(views), stages=run.stages)
    _snap(run_off)  # off by default: the primitives are the network's
    assert run_off.view_prims[0] is views[0]


def test_a_plane_no_view_shows_is_not_the_floor() -> None:
    """A horizontal plane 0.3 m under the floor (hidden by it in the view) is lower, but not the floor."""
    rects = room(table=False, slanted=False)
    rects.append(Rect((0.0, 2.5, -0.3), (1, 0, 0), (0, 1, 0), 1.0, 1.0, "other"))
    sc = scene(pitch_deg=30, roll_deg=0, yaw_deg=0, rects=rects)
    g = sc.gravity()
    prims = snap_primitives(sc.prims, g, 20.0)[
        0
    ]  # the product's segment size (a few edge pixels are no view)
    rec = build_planes(reconstruction(prims, g), ReconstructOptions(), backend="reference")
    hidden = {int(i) for i in rec.primitive_plane[sc.source == len(rects) - 1]}
    floor = next(p for p in rec.planes if p.kind == "floor")
    assert floor.id not in hidden and sum(floor.pixel_counts.values()) > 0
    assert rec.gravity.floor_height_m == pytest.approx(1.5, abs=0.02)  # not 1.8
