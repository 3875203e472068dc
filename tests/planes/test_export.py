"""Deliverables: write_artifacts, GLB (Khronos validator, structure, frames), PLY, PNGs, result.json."""

from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest
import trimesh
from glb_validation import errors, validate, validator_problem

from plana3r_core.export import VIEW_FILES, glb, images, ply, write_artifacts
from plana3r_core.export.result_schema import ResultSummary
from plana3r_core.export.summary import build_summary
from plana3r_core.options import ReconstructOptions
from plana3r_core.reconstruction import Reconstruction

ALL = ReconstructOptions(outputs=["glb", "glb_textured", "ply", "views", "json"])


@pytest.fixture(scope="module")
def artifacts(planes_recon, tmp_path_factory):
    out = tmp_path_factory.mktemp("artifacts")
    return out, write_artifacts(planes_recon, out, ALL)


def test_write_artifacts_layout(artifacts, planes_recon):
    out, paths = artifacts
    expected = {"result.json", "scene.glb", "scene_textured.glb", "primitives.ply"}
    expected |= {f"views/{k}/{f}" for k in range(2) for f in VIEW_FILES}
    assert set(paths) == expected
    for name, path in paths.items():
        assert path == out / name and path.stat().st_size > 0
    assert not list(out.rglob("*.tmp"))  # atomic writes leave no temporaries
    assert "export" in planes_recon.timings_ms


def test_outputs_option_selects_files(planes_recon, tmp_path):
    paths = write_artifacts(planes_recon, tmp_path, ReconstructOptions(outputs=["json"]))
    assert set(paths) == {"result.json"}


def test_unsegmented_reconstruction_is_rejected(tmp_path):
    from planes_fixtures import room_reconstruction

    with pytest.raises(ValueError, match="build_planes"):
        write_artifacts(room_reconstruction(), tmp_path, ALL)


@pytest.mark.parametrize("name", ["scene.glb", "scene_textured.glb"])
def test_glb_passes_khronos_validator(artifacts, name):
    problem = validator_problem()
    assert problem is None, problem
    report = validate(artifacts[1][name])
    assert report["mimeType"] == "model/gltf-binary"
    assert errors(report) == [], errors(report)
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"]


def _accessor(data: bytes, tree: dict, index: int) -> np.ndarray:
    """Read a glTF accessor from a GLB's binary chunk."""
    acc = tree["accessors"][index]
    view = tree["bufferViews"][acc["bufferView"]]
    json_len = struct.unpack_from("<I", data, 12)[0]
    bin_start = 20 + json_len + 8
    dtype = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    start = bin_start + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(data, dtype, acc["count"] * width, start).reshape(acc["count"], width)


def test_glb_structure_frames_and_extras(artifacts, planes_recon):
    data = artifacts[1]["scene.glb"].read_bytes()
    tree = glb.read_glb_json(data)
    nodes = {n["name"]: n for n in tree["nodes"]}
    root = nodes[glb.ROOT]
    np.testing.assert_allclose(np.array(root["matrix"]).reshape(4, 4).T, np.diag([1.0, -1, -1, 1]))
    plane_nodes = [n for n in nodes if n.startswith("plane_")]
    assert sorted(plane_nodes) == [f"plane_{p.id:03d}" for p in planes_recon.planes]
    assert set(root["children"]) >= {tree["nodes"].index(nodes[n]) for n in plane_nodes}
    extras = tree["scenes"][0]["extras"]
    assert extras["units"] == "meters" and extras["frame"] == "camera1_opencv"
    assert extras["gltf_from_opencv"] == np.diag([1.0, -1, -1, 1]).tolist()
    assert [p["plane_id"] for p in extras["planes"]] == [p.id for p in planes_recon.planes]
    # camera nodes carry T_1_from_k; their frustum meshes are lines
    cam1 = nodes["camera_1"]
    np.testing.assert_allclose(
        np.array(cam1["matrix"]).reshape(4, 4).T, planes_recon.views[1].T_1_from_k, atol=1e-12
    )
    frustum = tree["meshes"][nodes["camera_1_frustum"]["mesh"]]
    assert frustum["primitives"][0]["mode"] == 1
    # plane mesh vertices stay metric in the OpenCV frame and lie on their plane; colours from the palette
    scene = trimesh.load(artifacts[1]["scene.glb"], file_type="glb", force="scene")
    for plane in planes_recon.planes:
        name = f"plane_{plane.id:03d}"
        node = nodes[name]
        assert node["extras"]["offset_m"] == pytest.approx(plane.offset)
        mesh = scene.geometry[name]
        assert np.abs(plane.distance(mesh.vertices)).max() < 1e-5
        colours = _accessor(
            data, tree, tree["meshes"][node["mesh"]]["primitives"][0]["attributes"]["COLOR_0"]
        )
        assert (colours[:, :3] == plane.colour).all()
        assert len(mesh.faces) == 2 * len(plane.members)
        # faces wind counter-clockwise seen from the normal side: face normals agree with the plane normal
        assert (mesh.face_normals @ plane.normal > 0.999).all()
    # in glTF coordinates (after the root rotation), the floor's normal points up (+y)
    floor = next(p for p in planes_recon.planes if p.normal[1] < -0.9)
    n_gl = np.diag([1.0, -1, -1]) @ floor.normal
    assert n_gl[1] > 0.99


def test_ply_round_trip(artifacts, planes_recon):
    data = artifacts[1]["primitives.ply"].read_bytes()
    head, body = data.split(b"end_header\n", 1)
    P = len(planes_recon.primitives)
    assert b"element vertex %d" % (4 * P) in head and b"element face %d" % (2 * P) in head
    verts = np.frombuffer(body[: 4 * P * ply.VERTEX.itemsize], ply.VERTEX)
    faces = np.frombuffer(body[4 * P * ply.VERTEX.itemsize :], ply.FACE)
    assert len(faces) == 2 * P
    np.testing.assert_array_equal(faces["plane_id"][::2], planes_recon.primitive_plane)
    c0 = planes_recon.primitives.centers[0].numpy()
    corners = np.stack([verts["x"][:4], verts["y"][:4], verts["z"][:4]], 1)
    np.testing.assert_allclose(corners.mean(0), c0, atol=1e-5)
    mesh = trimesh.load(artifacts[1]["primitives.ply"], process=False)
    assert len(mesh.vertices) == 4 * P and len(mesh.faces) == 2 * P


def test_view_pngs_round_trip(artifacts, planes_recon):
    paths = artifacts[1]
    for v in planes_recon.views:
        labels = images.read_png(paths[f"views/{v.index}/labels.png"].read_bytes())
        assert labels.dtype == np.uint16
        np.testing.assert_array_equal(labels, v.labels)
        depth = images.read_png(paths[f"views/{v.index}/depth.png"].read_bytes())
        assert depth.dtype == np.uint16
        assert ((depth == 0) == (v.plane_depth == 0)).all()
        assert np.abs(depth / 1000.0 - v.plane_depth).max() <= 0.0005 + 1e-6
        seg = images.read_png(paths[f"views/{v.index}/segmentation.png"].read_bytes())
        assert seg.shape == (v.height, v.width, 3)
        np.testing.assert_array_equal(seg[v.labels == 0], v.image[v.labels == 0])
        normal = images.read_png(paths[f"views/{v.index}/normal.png"].read_bytes())
        np.testing.assert_array_equal(normal[v.plane_depth == 0], 0)


def test_png_encoders_hand_computed():
    d = np.array([[0.0, 1.2344], [70.0, np.nan]])
    np.testing.assert_array_equal(images.depth_to_mm(d), [[0, 1234], [0, 0]])
    # edges: halves to even (rint), the 65.535 m limit, infinities, negatives, 1-D and 3-D input
    d = np.array([0.0005, 0.0015, 65.535, 65.5356, np.inf, -np.inf, -1.0, -0.0, np.nan])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # invalid values are zeroed before the integer cast, not by it
        np.testing.assert_array_equal(images.depth_to_mm(d), [0, 2, 65535, 0, 0, 0, 0, 0, 0])
    assert images.depth_to_mm(np.full((2, 3, 4), 0.002)).tolist() == np.full((2, 3, 4), 2).tolist()
    n = np.array([[[0, 0, -1.0], [0, 0, 0]]])
    np.testing.assert_array_equal(images.normal_to_rgb(n), [[[128, 128, 0], [0, 0, 0]]])
    with pytest.raises(ValueError):
        images.labels_png(np.zeros((2, 2, 2), np.uint16))


def test_result_json_schema_round_trip(artifacts, planes_recon):
    raw = artifacts[1]["result.json"].read_text()
    summary = ResultSummary.model_validate_json(raw)
    assert summary.model_dump() == json.loads(raw)
    assert summary == ResultSummary.model_validate(summary.model_dump())
    assert summary.counts.planes == len(planes_recon.planes) == len(summary.planes)
    assert summary.counts.primitives == len(planes_recon.primitives)
    v1 = summary.views[1]
    np.testing.assert_allclose(np.array(v1.T_1_from_k), planes_recon.views[1].T_1_from_k)
    # quaternion of the 5° turn about y, w >= 0
    a = np.deg2rad(5) / 2
    np.testing.assert_allclose(v1.quaternion_wxyz, [np.cos(a), 0, np.sin(a), 0], atol=1e-9)
    assert v1.translation_m == pytest.approx([0.3, 0.0, 0.0])
    for p, plane in zip(summary.planes, planes_recon.planes, strict=True):
        assert p.id == plane.id and p.colour == list(plane.colour)
        assert p.pixel_count == {str(k): plane.pixel_counts[k] for k in range(2)}
        assert len(p.boundary) >= 3 and np.abs(plane.distance(np.array(p.boundary))).max() < 1e-5
    assert set(summary.timings_ms) >= {"merge", "segment", "export"}


def test_result_schema_rejects_bad_values(planes_recon):
    good = build_summary(planes_recon).model_dump()
    bad = json.loads(json.dumps(good))
    bad["views"][0]["quaternion_wxyz"] = [-1.0, 0, 0, 0]
    with pytest.raises(ValueError, match="w >= 0"):
        ResultSummary.model_validate(bad)
    bad = json.loads(json.dumps(good))
    bad["views"][0]["K"][0][0] = float("inf")
    with pytest.raises(ValueError):
        ResultSummary.model_validate(bad)
    bad = json.loads(json.dumps(good))
    bad["counts"]["planes"] += 1
    with pytest.raises(ValueError, match="counts"):
        ResultSummary.model_validate(bad)
    bad = json.loads(json.dumps(good))
    bad["unexpected"] = 1
    with pytest.raises(ValueError):
        ResultSummary.model_validate(bad)


def test_empty_scene_exports(tmp_path):
    from planes_fixtures import make_view

    from plana3r_core.planes.stage import build_planes
    from plana3r_core.primitives import Primitives

    recon = Reconstruction(model="empty", views=[make_view(0, np.eye(4))], primitives=Primitives.empty())
    build_planes(recon, ReconstructOptions(), backend="reference")
    paths = write_artifacts(recon, tmp_path, ALL)
    assert (images.read_png(paths["views/0/labels.png"].read_bytes()) == 0).all()
    assert errors(validate(paths["scene.glb"])) == []
    data = paths["scene.glb"].read_bytes()
    assert struct.unpack_from("<4s", data)[0] == b"glTF"


def test_textured_glb_uvs_project_into_the_best_view(artifacts, planes_recon):
    data = artifacts[1]["scene_textured.glb"].read_bytes()
    tree = glb.read_glb_json(data)
    nodes = {n["name"]: n for n in tree["nodes"]}
    assert 1 <= len(tree["images"]) <= len(planes_recon.views)  # one texture per view used, shared
    for plane in planes_recon.planes:
        prim = tree["meshes"][nodes[f"plane_{plane.id:03d}"]["mesh"]]["primitives"][0]
        uv = _accessor(data, tree, prim["attributes"]["TEXCOORD_0"]).astype(float)
        V = _accessor(data, tree, prim["attributes"]["POSITION"]).astype(float)
        k = max(sorted(plane.pixel_counts), key=lambda v: plane.pixel_counts[v])
        view = planes_recon.views[k]
        T = np.linalg.inv(view.T_1_from_k)
        Xk = V @ T[:3, :3].T + T[:3, 3]
        px = Xk @ view.K.T
        u, v = px[:, 0] / px[:, 2], px[:, 1] / px[:, 2]
        # glTF texture coordinates: origin at the image's top-left corner, v down; pixel centres at integers
        expected = np.stack([(u + 0.5) / view.width, (v + 0.5) / view.height], 1).clip(0, 1)
        np.testing.assert_allclose(uv, expected, atol=1e-5)


def test_artifacts_are_readable_by_other_processes(artifacts):
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    for path in artifacts[1].values():
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask


def test_textured_glb_mixes_textured_and_vertex_coloured_planes(planes_recon, tmp_path):
    import copy

    recon = copy.deepcopy(planes_recon)
    recon.planes[1].pixel_counts = {}  # seen in no view: vertex-coloured, not textured
    path = tmp_path / "mixed.glb"
    data = glb.export_glb(recon, textured=True)
    path.write_bytes(data)
    report = validate(path)
    assert errors(report) == [] and report["issues"]["numWarnings"] == 0, report["issues"]["messages"]
    tree = glb.read_glb_json(data)
    nodes = {n["name"]: n for n in tree["nodes"]}
    for k, plane in enumerate(recon.planes):
        prim = tree["meshes"][nodes[f"plane_{plane.id:03d}"]["mesh"]]["primitives"][0]
        material = tree["materials"][prim["material"]]
        V = _accessor(data, tree, prim["attributes"]["POSITION"])
        faces = _accessor(data, tree, prim["indices"]).reshape(-1, 3)
        assert len(V) == 4 * len(plane.members) and len(faces) == 2 * len(plane.members)
        assert faces.max() == len(V) - 1
        assert np.abs(plane.distance(V.astype(float))).max() < 1e-5
        if k == 1:
            assert "TEXCOORD_0" not in prim["attributes"] and material["name"] == "plane"
            assert (_accessor(data, tree, prim["attributes"]["COLOR_0"])[:, :3] == plane.colour).all()
        else:
            assert "COLOR_0" not in prim["attributes"] and material["name"].startswith("view_")


def test_rectangle_corners_equal_the_signed_radius_products_bit_for_bit():
    from plana3r_core.export.rectangles import rectangle_corners

    rng = np.random.default_rng(5)
    C, R, r = rng.normal(size=(500, 3)), rng.normal(size=(500, 3, 3)), rng.uniform(0, 1, (500, 2))
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    local = signs[None] * r[:, None, :]
    expected = C[:, None, :] + (R[:, None, :, 0] * local[:, :, 0:1] + R[:, None, :, 1] * local[:, :, 1:2])
    np.testing.assert_array_equal(rectangle_corners(C, R, r), expected)


def test_result_json_carries_the_floor_and_the_scale():
    from planes_fixtures import room_reconstruction

    from plana3r_core.planes.stage import build_planes
    from plana3r_core.twoview.floor import FloorCue

    recon = room_reconstruction()
    recon.floor = FloorCue(np.array([0.0, -1.0, 0.0]), 1.2, "photos", 40, 0.4, 0.01, 3.0, 0.9)
    recon.floor_scale = {"network_baseline_m": 0.3, "fused_baseline_m": 0.33, "factor": 1.1,
                         "floor_factor": 1.2, "floor_weight": 0.5, "reason": "network+floor"}  # fmt: skip
    build_planes(recon, ReconstructOptions(), backend="reference")
    doc = json.loads(build_summary(recon).model_dump_json())
    ResultSummary.model_validate(doc)
    floors = [p for p in doc["planes"] if p["floor"]]
    assert len(floors) == 1 and doc["floor"]["plane"] == floors[0]["id"]
    assert floors[0]["normal"][1] < -0.99 and floors[0]["offset"] == pytest.approx(1.2, abs=0.02)
    assert doc["floor"]["camera_height_m"] == pytest.approx(1.2)
    assert doc["scale_source"] == "network+floor" and doc["scale"]["factor"] == pytest.approx(1.1)
    recon.floor, recon.floor_scale = None, None
    build_planes(recon, ReconstructOptions(), backend="reference")
    doc = json.loads(build_summary(recon).model_dump_json())
    assert doc["floor"] is None and doc["scale"] is None and doc["scale_source"] == "network"
    assert not any(p["floor"] for p in doc["planes"])
