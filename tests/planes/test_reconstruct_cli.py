"""`plana3r reconstruct` end to end on a real pair with the tiny model, and its input handling."""

from __future__ import annotations

import json

import numpy as np
import pytest
from export_checks import check_nerfstudio, check_no_file_is_empty, check_point_cloud
from glb_validation import errors, validate

from plana3r_cli.main import main
from plana3r_core.commands.reconstruct import read_intrinsics
from plana3r_core.export import images
from plana3r_core.export.result_schema import ResultSummary
from plana3r_core.model import get_config


def test_reconstruct_real_pair_end_to_end(real_pair_dir, tmp_path, capsys):
    assert get_config("tiny").name == "tiny"  # the model this test runs must be registered
    scene = json.loads((real_pair_dir / "scene.json").read_text())
    rgb = [real_pair_dir / f["rgb"] for f in scene["frames"][:2]]
    out = tmp_path / "out"
    rc = main(["reconstruct", str(rgb[0]), str(rgb[1]), "--intrinsics", str(real_pair_dir / "intrinsics.txt"),
               "--model", "tiny", "--out", str(out)])  # fmt: skip
    assert rc == 0
    assert "2 views" in capsys.readouterr().out
    summary = ResultSummary.model_validate_json((out / "result.json").read_text())
    assert summary.model == "tiny" and summary.counts.views == 2
    np.testing.assert_allclose(summary.views[0].T_1_from_k, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(summary.views[1].K, scene["K"])
    assert summary.views[1].width == scene["width"] and summary.views[1].height == scene["height"]
    assert {"merge", "segment", "export"} <= set(summary.timings_ms)
    for k in range(2):
        for name in ("segmentation", "labels", "depth", "normal"):
            arr = images.read_png((out / "views" / str(k) / f"{name}.png").read_bytes())
            assert arr.shape[:2] == (scene["height"], scene["width"])
        labels = images.read_png((out / "views" / str(k) / "labels.png").read_bytes())
        assert labels.dtype == np.uint16
        ids = {p.id for p in summary.planes}
        assert set(np.unique(labels).tolist()) <= ids | {0}
        for p in summary.planes:
            assert p.pixel_count[str(k)] == int((labels == p.id).sum())
    assert (out / "primitives.ply").read_bytes().startswith(b"ply\n")
    assert errors(validate(out / "scene.glb")) == []


def test_reconstruct_one_photo(real_pair_dir, tmp_path, capsys):
    """One image runs as the pair (image, image): planes and depth of that view, no pose."""
    scene = json.loads((real_pair_dir / "scene.json").read_text())
    out = tmp_path / "one"
    image, K = real_pair_dir / "rgb" / "0000.jpg", real_pair_dir / "intrinsics.txt"
    args = [str(image), "--intrinsics", str(K), "--outputs", "views,json", "--out", str(out)]
    rc = main(["reconstruct", *args])
    assert rc == 0
    text = capsys.readouterr().out
    assert "1 views" in text and "no pose" in text and "view 1 (views/0/)" in text
    summary = ResultSummary.model_validate_json((out / "result.json").read_text())
    assert summary.counts.views == 1 and len(summary.views) == 1
    np.testing.assert_allclose(summary.views[0].T_1_from_k, np.eye(4), atol=1e-9)
    assert summary.counts.planes >= 1 and len(summary.planes) == summary.counts.planes
    depth = images.read_png((out / "views" / "0" / "depth.png").read_bytes())
    assert depth.shape == (scene["height"], scene["width"]) and (depth > 0).mean() > 0.5  # mm, 0 = none
    assert not (out / "views" / "1").exists()


def test_read_intrinsics_formats(tmp_path):
    K = np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]])
    txt = tmp_path / "K.txt"
    np.savetxt(txt, K)
    assert all(np.array_equal(k, K) for k in read_intrinsics(txt, 3)) and len(read_intrinsics(txt, 3)) == 3
    js = tmp_path / "K.json"
    js.write_text(json.dumps([K.tolist(), (K * [[2], [2], [1]]).tolist()]))
    ks = read_intrinsics(js, 2)
    assert ks[1][0, 0] == 1000.0
    with pytest.raises(ValueError, match="one per image"):
        read_intrinsics(js, 3)
    obj = tmp_path / "scene.json"
    obj.write_text(json.dumps({"K": K.tolist()}))
    assert np.array_equal(read_intrinsics(obj, 2)[1], K)
    api = tmp_path / "api.json"  # the API's own form works too: one object, or one per image
    api.write_text(json.dumps({"fx": 500.0, "fy": 510.0, "cx": 320, "cy": 240}))
    assert all(np.array_equal(k, K) for k in read_intrinsics(api, 2))
    api.write_text(json.dumps({"intrinsics": [{"fx": 500.0, "fy": 510.0, "cx": 320, "cy": 240}] * 2}))
    assert np.array_equal(read_intrinsics(api, 2)[1], K)
    api.write_text(json.dumps({"fx": 500.0, "fy": 510.0, "cx": 320}))
    with pytest.raises(ValueError, match="cy must be a number"):
        read_intrinsics(api, 2)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match="3x3"):
        read_intrinsics(bad, 2)
    with pytest.raises(ValueError, match="not found"):
        read_intrinsics(tmp_path / "missing.txt", 2)


def test_reconstruct_bad_input_is_a_clear_error(tmp_path, capsys, real_pair_dir):
    rgb = sorted((real_pair_dir / "rgb").iterdir())
    rc = main(["reconstruct", str(rgb[0]), str(tmp_path / "nope.jpg"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "image not found" in capsys.readouterr().err
    junk = tmp_path / "junk.jpg"
    junk.write_bytes(b"not an image")
    rc = main(["reconstruct", str(rgb[0]), str(junk), "--out", str(tmp_path / "o")])
    assert rc == 2 and "cannot read image" in capsys.readouterr().err
    rc = main(["reconstruct", str(rgb[0]), str(rgb[1]), "--outputs", "glb,gif", "--out", str(tmp_path / "o")])
    assert rc == 2 and "unknown outputs" in capsys.readouterr().err
    missing = tmp_path / "K.txt"
    rc = main(
        ["reconstruct", str(rgb[0]), str(rgb[1]), "--intrinsics", str(missing), "--out", str(tmp_path / "o")]
    )
    assert rc == 2 and "intrinsics file not found" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_reconstruct_writes_the_tool_exports(real_pair_dir, tmp_path, capsys):
    """`--outputs` takes the exports for other tools and writes them into --out."""
    import zipfile

    scene = json.loads((real_pair_dir / "scene.json").read_text())
    rgb = [str(real_pair_dir / f["rgb"]) for f in scene["frames"][:2]]
    out = tmp_path / "exports"
    args = [*rgb, "--intrinsics", str(real_pair_dir / "intrinsics.txt"), "--out", str(out)]
    rc = main(["reconstruct", *args, "--outputs", "json,colmap,nerfstudio,pointcloud,usdz"])
    assert rc == 0, capsys.readouterr().err
    files = {p.name for p in out.iterdir()}
    assert files == {"result.json", "colmap.zip", "nerfstudio.zip", "pointcloud.ply", "scene.usdz"}
    assert "sparse/0/images.bin" in zipfile.ZipFile(out / "colmap.zip").namelist()
    blobs = {p.name: p.read_bytes() for p in out.iterdir()}
    check_no_file_is_empty(blobs)
    result = json.loads(blobs["result.json"])
    check_point_cloud(blobs["pointcloud.ply"], result)  # every vertex projects into its own pixel
    check_nerfstudio(blobs["nerfstudio.zip"], result)  # frames = the convention's literals x T_1_from_k
    assert main(["reconstruct", *args, "--outputs", "json,colmp"]) == 2
    assert "colmap" in capsys.readouterr().err  # the error names the valid outputs
