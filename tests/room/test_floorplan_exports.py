"""layout.json, floorplan.svg and floorplan.dxf of a synthetic room, read back by their own tools; the
result.json fields of the room; the bad inputs (no floor, no walls, nothing at all) that must still succeed.
"""

from __future__ import annotations

import json

import ezdxf
import numpy as np
import pytest
from layout_rooms import reconstruct_room, ring_cameras, room

from plana3r_core.export import write_artifacts
from plana3r_core.export.result_schema import ResultSummary
from plana3r_core.options import ReconstructOptions

OPTIONS = ReconstructOptions(outputs=["json", "floorplan"])


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    scene = room(3)
    run = reconstruct_room(scene, ring_cameras(scene))
    out = tmp_path_factory.mktemp("plan")
    paths = write_artifacts(run.recon, out, OPTIONS)
    return run, out, paths


def test_the_floorplan_output_writes_the_three_files(written):
    _, out, paths = written
    assert {"layout.json", "floorplan.svg", "floorplan.dxf"} <= set(paths)
    result = json.loads((out / "result.json").read_text())
    assert result["skipped_outputs"] == []


def test_dxf_opens_with_a_clean_audit_metres_and_the_walls_of_layout_json(written):
    _, out, _ = written
    layout = json.loads((out / "layout.json").read_text())
    doc = ezdxf.readfile(out / "floorplan.dxf")
    auditor = doc.audit()
    assert not auditor.has_errors and not auditor.has_fixes, auditor.errors
    assert doc.header["$INSUNITS"] == 6
    msp = doc.modelspace()
    walls = [e for e in msp.query("LWPOLYLINE") if e.dxf.layer == "WALLS"]
    assert len(walls) == len(layout["walls"]) >= 4
    for e, w in zip(walls, layout["walls"], strict=True):
        pts = np.array([p[:2] for p in e.get_points("xy")])
        assert np.linalg.norm(pts[1] - pts[0]) == pytest.approx(w["length_m"], abs=1e-3)
        assert e.dxf.const_width > 0
    dims = list(msp.query("DIMENSION"))
    assert len(dims) == len(layout["walls"])
    for d, w in zip(dims, layout["walls"], strict=True):
        assert d.dxf.layer == "DIMENSIONS"
        assert d.get_measurement() == pytest.approx(w["length_m"], abs=1e-3)
    floor = [e for e in msp.query("LWPOLYLINE") if e.dxf.layer == "FLOOR"]
    assert len(floor) == len(layout["floor"]["polygons"]) >= 1


def test_layout_json_agrees_with_the_room_and_result_json(written):
    run, out, _ = written
    layout = json.loads((out / "layout.json").read_text())
    result = ResultSummary.model_validate_json((out / "result.json").read_text())
    Lx, Ly, _ = run.scene.room
    assert layout["frame"] == "gravity" and layout["units"] == "m"
    assert layout["enclosed_area_m2"] == pytest.approx(Lx * Ly, rel=0.02)
    assert layout["floor"]["area_m2"] == pytest.approx(Lx * Ly, rel=0.02)
    assert layout["floor"]["z_m"] == pytest.approx(0.0, abs=0.01)  # the floor at z = 0 in the gravity frame
    closed = sorted(w["length_m"] for w in layout["walls"] if w["closed"])[-4:]
    np.testing.assert_allclose(closed, sorted([Lx, Lx, Ly, Ly]), rtol=0.02)
    assert [round(w.length_m, 4) for w in result.layout.walls] == [w["length_m"] for w in layout["walls"]]
    assert result.layout.floor_area_m2 == pytest.approx(layout["floor"]["area_m2"], abs=1e-4)
    assert result.layout.corners == len(layout["corners"]) >= 4
    assert len(layout["cameras"]) == 8
    # the scale is the fixture's truth, but no hint was given: the product says the network's
    assert result.layout.confidence == "network" and "network's scale" in result.layout_warning
    for p in result.planes:
        d = p.dimensions
        assert d is not None and d.frame == "gravity" and d.confidence == "network"
        assert d.area_m2 == pytest.approx(p.area_m2)
        assert d.kind in ("floor", "ceiling", "wall", "other")


def test_svg_has_the_wall_lengths_as_text_and_a_scale_bar(written):
    _, out, _ = written
    layout = json.loads((out / "layout.json").read_text())
    svg = (out / "floorplan.svg").read_text()
    for w in layout["walls"]:
        if w["closed"] or w["length_m"] >= 0.5:
            assert f"{w['length_m']:.2f} m" in svg
    assert 'class="scale-bar"' in svg and svg.count('class="camera"') == 8


def _without(run, kind: str) -> None:
    for p in run.recon.planes:
        if p.kind == kind:
            p.kind = "other"


@pytest.mark.parametrize("missing", ["floor", "wall", "both"])
def test_no_floor_or_no_walls_still_succeeds_with_a_warning(tmp_path, missing):
    scene = room(3)
    run = reconstruct_room(scene, ring_cameras(scene, n=2))
    for kind in ("floor", "wall") if missing == "both" else (missing,):
        _without(run, kind)
    paths = write_artifacts(run.recon, tmp_path, OPTIONS)
    layout = json.loads((tmp_path / "layout.json").read_text())
    result = json.loads((tmp_path / "result.json").read_text())
    warning = layout["layout_warning"]
    assert warning == result["layout_warning"]
    if missing in ("floor", "both"):
        assert layout["floor"]["polygons"] == [] and layout["floor"]["area_m2"] == 0.0
        assert "no floor plane" in warning
    if missing in ("wall", "both"):
        assert layout["walls"] == [] and layout["corners"] == [] and layout["outline"] is None
        assert "no wall planes" in warning
    if missing == "both":
        assert "floorplan.svg" not in paths and "floorplan.dxf" not in paths
        skipped = {s["output"]: s["reason"] for s in result["skipped_outputs"]}
        assert set(skipped) == {"floorplan.svg", "floorplan.dxf"}
        assert (
            "no floor and no walls" in skipped["floorplan.svg"]
            and "no wall planes" in skipped["floorplan.svg"]
        )
    else:
        assert {"floorplan.svg", "floorplan.dxf"} <= set(paths)
        assert not ezdxf.readfile(tmp_path / "floorplan.dxf").audit().has_errors


def test_without_gravity_the_plan_says_so_and_the_dimensions_name_their_frame(tmp_path):
    scene = room(3)
    run = reconstruct_room(scene, ring_cameras(scene, n=2))
    run.recon.gravity = None  # the room stage did not run: camera 1 taken as upright
    write_artifacts(run.recon, tmp_path, OPTIONS)
    result = json.loads((tmp_path / "result.json").read_text())
    assert "the room stage did not run" in result["layout_warning"]
    assert result["layout"]["gravity_source"] == "none"
    assert {p["dimensions"]["frame"] for p in result["planes"]} == {"camera-upright"}
