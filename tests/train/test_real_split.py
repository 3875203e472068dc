"""The real-data split (disjoint training / evaluation frames), per-source intrinsics through the readers, the
packed training split and its samples.  Everything runs on small generated folders with the layout of
the full real-data sets (scene.json, uint16 mm depth PNGs, pairs_index.json), not on the shared data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from plana3r_core.data.prepare import crop_resize, resize_crop_to, window_normals
from plana3r_core.data.real import load_scene
from plana3r_core.data.realpack import PackedReal, pack_training_split
from plana3r_core.data.split import (
    EVAL,
    HOLOLENS_EVAL_START,
    HOLOLENS_TRAIN_END,
    TRAIN,
    assert_disjoint,
    evaluation_pairs,
    pair_keys,
    split_frames,
    training_pairs,
)

from .real_fixture import (
    SOURCES_GEOMETRY,
    _plane_depth,
    _plane_frame,
    _write_scene,
    make_real_root,
)


def test_split_frames_are_disjoint_and_follow_the_rules(tmp_path) -> None:
    root = make_real_root(tmp_path)
    frames = split_frames(root)
    train = {f.key for f in frames[TRAIN]}
    ev = {f.key for f in frames[EVAL]}
    assert train and ev and not train & ev
    holo_ids = [f"{3 * (i + 1):05d}" for i in range(125)]
    assert {k[2] for k in train if k[0] == "hololens_dvmvs"} == set(holo_ids[:HOLOLENS_TRAIN_END])
    assert {k[2] for k in ev if k[0] == "hololens_dvmvs"} == set(holo_ids[HOLOLENS_EVAL_START:])
    assert {k[0] for k in train} == {"hololens_dvmvs", "tum_fr3_long_office", "nyu_slambook_weakpose",
                                     "nyu_metric3d_singleview"}  # fmt: skip
    assert {k[0] for k in ev} == {"hololens_dvmvs", "demon_tum_rgbd", "tum_fr1_pairs_lucassheng"}
    assert not any(k[0].startswith("scannet") for k in train | ev)

    refs = training_pairs(root)
    sets = evaluation_pairs(root)
    assert_disjoint(refs, sets)
    used = {k for r in refs for k in pair_keys(r)}
    assert used <= train
    assert {k for rs in sets.values() for r in rs for k in pair_keys(r)} <= ev
    assert len(sets["demon_tum_rgbd"]) == 6 and len(sets["tum_fr1_pairs_lucassheng"]) == 1
    assert 0 < len(sets["hololens_dvmvs"]) <= 40
    # NYU frames are single views (frame, frame); TUM pairs need a pose on both and depth on one
    nyu = [r for r in refs if r.scene_dir.parent.name.startswith("nyu")]
    assert len(nyu) == 5 and all(r.frame0 == r.frame1 for r in nyu)
    tum = [r for r in refs if r.scene_dir.parent.name == "tum_fr3_long_office"]
    assert tum and all("13418479" + "00.5" not in (r.frame0, r.frame1) for r in tum)  # the unposed frame


def test_assert_disjoint_catches_a_shared_frame(tmp_path) -> None:
    root = make_real_root(tmp_path)
    sets = evaluation_pairs(root)
    leaked = training_pairs(root) + [sets["demon_tum_rgbd"][0]]
    with pytest.raises(ValueError, match="both splits"):
        assert_disjoint(leaked, sets)


@pytest.mark.parametrize("source", sorted(SOURCES_GEOMETRY))
def test_intrinsics_follow_resize_and_crops_per_source(source: str) -> None:
    """Pack-size resize, then a zoom crop to the network size: the depth and colour at every output pixel are
    those of the ray K'^-1 (u, v, 1) of the new K."""
    W, H, K = SOURCES_GEOMETRY[source]
    K = np.asarray(K, float)
    rgb, dm = _plane_frame(W, H, K)
    img, d, K1 = resize_crop_to(rgb, dm.astype(np.float32) / 1000, K, 320, 240)
    assert img.shape == (3, 240, 320) and d.shape == (240, 320)
    assert np.isclose(K1[0, 0] / K1[1, 1], K[0, 0] / K[1, 1])  # one scale for both axes
    for box in [(0, 0, 320, 240), (31, 17, 270, 203), (64, 48, 256, 192)]:
        img2, d2, K2 = crop_resize(img, d, K1, box, 256, 192)
        truth = _plane_depth(K2, 256, 192)
        assert np.abs(d2.numpy() / truth - 1).max() < 0.01
        v, u = np.meshgrid(np.arange(192.0), np.arange(256.0), indexing="ij")
        x = (u - K2[0, 2]) / K2[0, 0]
        inner = (slice(4, -4), slice(4, -4))  # resampling filters reach past the border
        assert np.abs(img2[0].numpy() * 255 - np.clip(128 + 180 * x, 0, 255))[inner].max() < 2.0


def test_separate_depth_camera_is_remapped_onto_depth_k(tmp_path) -> None:
    """ScanNet style: colour with its own K at another size; the reader resamples colour onto the depth
    camera, so colour and depth share K_depth."""
    Kc = np.array([[291.4, 0, 162.3], [0, 291.4, 121.2], [0, 0, 1]])  # 1296x968 colour K / 4
    Kd = np.array([[143.9, 0, 80.1], [0, 144.5, 60.0], [0, 0, 1]])  # 640x480 depth K / 4
    d = tmp_path / "scene"
    _write_scene(d, "scannet", ["0"], [False], [True], 324, 242, Kc.tolist(), True)
    _, dm = _plane_frame(160, 120, Kd)
    Image.fromarray(dm).save(d / "depth" / "0.png")
    meta = json.loads((d / "scene.json").read_text())
    meta["frames"][0]["depth"] = "depth/0.png"
    meta.update(K_depth=Kd.tolist(), depth_width=160, depth_height=120)
    (d / "scene.json").write_text(json.dumps(meta))
    rgb, depth, K = load_scene(d).read("0")
    assert rgb.shape == (120, 160, 3) and np.allclose(K, Kd)
    v, u = np.meshgrid(np.arange(120.0), np.arange(160.0), indexing="ij")
    x = (u - Kd[0, 2]) / Kd[0, 0]
    assert np.abs(rgb[..., 0] - np.clip(128 + 180 * x, 0, 255))[2:-2, 2:-2].max() < 2.5


def test_packed_split_samples_are_deterministic_and_consistent(tmp_path) -> None:
    root = make_real_root(tmp_path / "real", images=True, holo_frames=12)
    info = pack_training_split(root, tmp_path / "pack.npz", 64, 48)
    assert set(info["per_source"]) == {"hololens_dvmvs", "tum_fr3_long_office", "nyu_slambook_weakpose",
                                       "nyu_metric3d_singleview"}  # fmt: skip
    real = PackedReal(tmp_path / "pack.npz", 64, 48)
    a, b = real.sample((0, 5, 0)), real.sample((0, 5, 0))
    assert all(torch.equal(a[k], b[k]) or torch.isnan(a[k]).all() and torch.isnan(b[k]).all() for k in a)
    assert not torch.equal(real.sample((0, 6, 0))["rgb"], a["rgb"])
    assert a["rgb"].shape == (2, 3, 48, 64) and a["depth"].shape == (2, 48, 64)
    seen = set()
    for s in range(40):
        x = real.sample((1, s, 0))
        item = -1 - int(x["seed"])
        seen.add(real.sources[int(real.item_source[item])])
        for v in range(2):  # the packed K and depth still describe the plane of the generated frames
            if x["has_depth"][v]:
                truth = _plane_depth(x["K"][v].double().numpy(), 64, 48)
                assert np.abs(x["depth"][v].numpy() / truth - 1).max() < 0.02
                # the plane pseudo-labels cover the (one) plane and carry its normal
                lab = x["plane_id"][v]
                assert (lab > 0).float().mean() > 0.5
                true = -torch.tensor([0.1, -0.2, 1.0]) / torch.tensor([0.1, -0.2, 1.0]).norm()
                cos = (x["normal"][v][:, lab > 0] * true[:, None]).sum(0)
                assert float(cos.min()) > np.cos(np.radians(2.0))
        if x["T_1_from_2"].abs().sum() > 0:
            assert torch.isfinite(x["T_1_from_2"]).all()
    assert len(seen) >= 3


def test_window_normals_of_a_plane_and_of_an_edge() -> None:
    K = torch.tensor([[200.0, 0, 63.5], [0, 200.0, 47.5], [0, 0, 1]])
    d = torch.from_numpy(_plane_depth(K.double().numpy(), 128, 96)).float()
    n = window_normals(d, K, radius=3)
    true = torch.tensor([0.1, -0.2, 1.0]) / torch.tensor([0.1, -0.2, 1.0]).norm()
    inner = n[:, 5:-5, 5:-5].reshape(3, -1)
    assert torch.allclose(inner, -true[:, None].expand_as(inner), atol=1e-3)  # faces the camera
    d2 = d.clone()
    d2[:, 64:] += 1.0  # a depth step: windows across it are not planar
    n2 = window_normals(d2, K, radius=3)
    assert (n2[:, 40:56, 62:66].norm(dim=0) == 0).all()


def test_eval_spec_split_gives_one_set_per_evaluation_source(tmp_path) -> None:
    from plana3r_core.evaluation.evaluate import _scale_ratio
    from plana3r_core.evaluation.pairs import resolve

    root = make_real_root(tmp_path)
    sets = resolve(f"split:{root}")
    assert [s.name for s in sets] == ["demon_tum_rgbd", "hololens_dvmvs", "tum_fr1_pairs_lucassheng"]
    ev = {f.key for f in split_frames(root)[EVAL]}
    assert all(k in ev for s in sets for r in s.refs for k in pair_keys(r))
    gt = np.full((4, 5), 2.0)
    gt[0, 0] = 0  # invalid GT is ignored
    assert _scale_ratio([gt * 0.8, np.full((4, 5), 3.0)], [gt, None]) == pytest.approx(0.8)
