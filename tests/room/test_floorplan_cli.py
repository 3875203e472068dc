"""`plana3r reconstruct --outputs floorplan`: the wall lengths and the floor area printed; one image (a bad
input for a plan) still succeeds, with the layout's warning and the drawings listed as skipped."""

from __future__ import annotations

import json

import pytest
from layout_rooms import reconstruct_room, ring_cameras, room

from plana3r_cli.main import main
from plana3r_core.commands.reconstruct import _say_layout
from plana3r_core.room.layout import room_layout


def test_the_cli_prints_every_wall_length_and_the_floor_area(capsys):
    scene = room(3)
    run = reconstruct_room(scene, ring_cameras(scene))
    run.recon.layout = room_layout(run.recon)
    _say_layout(run.recon)
    text = capsys.readouterr().out
    Lx, Ly, _ = scene.room
    assert f"floor {Lx * Ly:.2f} m²" in text
    for w in run.recon.layout.walls:
        assert f"wall {w.id}: {w.length_m:.3f} m" in text
    closed = sorted(w.length_m for w in run.recon.layout.walls if w.closed)[-4:]
    assert closed == pytest.approx(sorted([Lx, Lx, Ly, Ly]), rel=0.02)
    assert text.count("(end to end)") >= 4


@pytest.mark.slow
def test_one_image_with_floorplan_succeeds_with_a_warning(real_pair_dir, tmp_path, capsys):
    out = tmp_path / "one"
    image, K = real_pair_dir / "rgb" / "0000.jpg", real_pair_dir / "intrinsics.txt"
    rc = main(
        ["reconstruct", str(image), "--intrinsics", str(K), "--outputs", "json,floorplan", "--out", str(out)]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "floor plan (network scale" in text and "layout warning: " in text and "one image" in text
    result = json.loads((out / "result.json").read_text())
    layout = json.loads((out / "layout.json").read_text())
    assert "one image" in result["layout_warning"] and layout["layout_warning"] == result["layout_warning"]
    assert result["layout"]["confidence"] == "network"
    made = {p.name for p in out.iterdir()}
    skipped = {s["output"] for s in result["skipped_outputs"]}
    # drawn when the plan has a floor or a wall, else listed as skipped with its reason: never both or none
    for name in ("floorplan.svg", "floorplan.dxf"):
        assert (name in made) != (name in skipped)
    for p in result["planes"]:
        assert p["dimensions"]["confidence"] == "network" and p["dimensions"]["scale_source"] == "network"
