"""Synthetic generator (determinism, exact GT consistency) and real-data readers."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from plana3r_core.data import (
    HELDOUT_SEED_BASE,
    NetworkSize,
    RealPairs,
    compute_pairs,
    generate_pair,
    load_scannet_folder,
    load_scene,
    read_pairs_index,
    resize_crop,
    sample_by_overlap,
    scale_crop_intrinsics,
)
from plana3r_core.data.prepare import normals_from_depth
from plana3r_core.data.real import DataFormatError, PairRef


@pytest.fixture(scope="module")
def pairs() -> list[dict[str, torch.Tensor]]:
    return [generate_pair(s) for s in range(12)]


def _backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    H, W = depth.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    K = K.double()
    z = depth.double()
    return torch.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)


def test_deterministic_by_seed() -> None:
    a, b = generate_pair(123), generate_pair(123)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    c = generate_pair(124)
    assert not torch.equal(a["rgb"], c["rgb"])


def test_shapes_and_ranges(pairs) -> None:
    baselines, overlaps = [], []
    for p in pairs:
        assert p["rgb"].shape == (2, 3, 192, 256) and p["rgb"].dtype == torch.float32
        assert p["depth"].shape == (2, 192, 256) and p["normal"].shape == (2, 3, 192, 256)
        assert p["rgb"].min() >= 0 and p["rgb"].max() <= 1
        assert (p["depth"] > 0).all() and (p["plane_id"] > 0).all()
        n = p["normal"]
        assert torch.allclose(n.norm(dim=1), torch.ones(()), atol=1e-4)
        T = p["T_world_from_cam"].double()
        assert torch.allclose(p["T_1_from_2"].double(), torch.linalg.inv(T[0]) @ T[1], atol=1e-5)
        R = p["T_1_from_2"][:3, :3].double()
        assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-5)
        baselines.append(float(p["T_1_from_2"][:3, 3].norm()))
        overlaps.append(float(p["overlap"]))
    assert min(baselines) >= 0.1 - 1e-4 and max(baselines) <= 1.5 + 1e-4
    assert min(overlaps) < 0.5 and max(overlaps) > 0.8, overlaps  # from little to high overlap


def test_normals_face_camera_and_match_depth(pairs) -> None:
    for p in pairs[:4]:
        for v in range(2):
            X = _backproject(p["depth"][v], p["K"][v])
            n = p["normal"][v].permute(1, 2, 0).double()
            assert ((n * X).sum(-1) < 0).all()  # facing the camera (rays point away from it)
            est = normals_from_depth(p["depth"][v], p["K"][v]).permute(1, 2, 0).double()
            ok = est.norm(dim=-1) > 0
            # interior pixels of one plane: finite-difference normals of the GT depth equal the GT normal
            same = ok.clone()
            pid = p["plane_id"][v]
            same[1:-1, 1:-1] &= (pid[1:-1, 1:-1] == pid[2:, 1:-1]) & (pid[1:-1, 1:-1] == pid[:-2, 1:-1])
            same[1:-1, 1:-1] &= (pid[1:-1, 1:-1] == pid[1:-1, 2:]) & (pid[1:-1, 1:-1] == pid[1:-1, :-2])
            cos = (est[same] * n[same]).sum(-1)
            assert cos.numel() > 1000 and torch.quantile(cos.float(), 0.01) > 0.999


def test_plane_ids_are_planes(pairs) -> None:
    p = pairs[0]
    X = _backproject(p["depth"][0], p["K"][0])
    n = p["normal"][0].permute(1, 2, 0).double()
    ids = p["plane_id"][0]
    for pid in ids.unique():
        m = ids == pid
        if m.sum() < 50:
            continue
        d = -(n[m] * X[m]).sum(-1)
        assert d.std() < 1e-3 * max(1.0, float(d.abs().mean()))  # one plane n·X + d = 0 per instance


def test_depth_reprojects_consistently_with_pose(pairs) -> None:
    """Back-projected view-1 depth lands on view 2's depth (exact GT) wherever it is not occluded, and never
    in front of what view 2 sees (view 2 would have hit that surface first)."""
    checked = 0
    for p in pairs:
        if float(p["overlap"]) < 0.2:
            continue
        X1 = _backproject(p["depth"][0], p["K"][0]).reshape(-1, 3)
        T21 = torch.linalg.inv(p["T_1_from_2"].double())
        Y = X1 @ T21[:3, :3].T + T21[:3, 3]
        K2 = p["K"][1].double()
        z = Y[:, 2]
        front = z > 0.05
        u = K2[0, 0] * Y[:, 0] / z + K2[0, 2]
        v = K2[1, 1] * Y[:, 1] / z + K2[1, 2]
        H, W = p["depth"].shape[1:]
        ui, vi = u.round().long(), v.round().long()
        inside = front & (ui >= 1) & (ui < W - 1) & (vi >= 1) & (vi < H - 1)
        # exact check only where the reprojection falls (almost) on a pixel centre of a smooth area
        centred = inside & ((u - ui).abs() < 0.1) & ((v - vi).abs() < 0.1)
        d2 = p["depth"][1].double()[vi[centred], ui[centred]]
        zc = z[centred]
        agree = (d2 - zc).abs() <= 1e-3 * zc
        assert agree.float().mean() > 0.5
        in_front = zc < d2 * (1 - 0.02)  # a view-1 surface point closer than view 2's nearest hit
        assert in_front.float().mean() < 0.02
        # plane ids agree across views where the depths agree
        id1 = p["plane_id"][0].reshape(-1)[centred][agree]
        id2 = p["plane_id"][1][vi[centred][agree], ui[centred][agree]]
        assert (id1 == id2).float().mean() > 0.98
        checked += 1
    assert checked >= 3


def test_heldout_seeds_generate() -> None:
    p = generate_pair(HELDOUT_SEED_BASE)
    assert int(p["seed"]) == HELDOUT_SEED_BASE


def test_resize_crop_transforms_intrinsics_exactly() -> None:
    K = np.array([[500.0, 0, 269.5], [0, 500.0, 169.2], [0, 0, 1]])
    rgb = np.zeros((360, 540, 3), np.uint8)
    depth = np.ones((360, 540), np.float32)
    img, d, K2 = resize_crop(rgb, depth, K, NetworkSize(256, 16))
    assert img.shape == (3, 160, 256) and d.shape == (160, 256)
    X = np.array([0.3, -0.2, 2.0])
    p = K @ X / X[2]
    p2 = K2 @ X / X[2]
    s = 256 / 540
    rh = round(360 * s)
    y0 = (rh - 160) // 2
    assert np.allclose(p2[0], (p[0] + 0.5) * s - 0.5, atol=1e-9)
    assert np.allclose(p2[1], (p[1] + 0.5) * (rh / 360) - 0.5 - y0, atol=1e-9)
    assert np.allclose(scale_crop_intrinsics(K, 1, 1, 0, 0), K)


def test_real_pair_reader_is_consistent(real_pair_dir) -> None:
    source = real_pair_dir.parent
    refs = [r for r in read_pairs_index(source) if r.scene_dir == real_pair_dir]
    assert len(refs) == 1
    sample = RealPairs(refs)[0]
    assert sample["rgb"].shape == (2, 3, 192, 256)
    K = sample["K"][0]
    assert torch.allclose(K[0, 0], torch.tensor(570.0 * 0.4))
    # GT pose + depth + K agree after resizing (real sensor depth: most, not all, points)
    from plana3r_core.data import overlap_fraction

    T21 = torch.linalg.inv(sample["T_1_from_2"])
    ov = overlap_fraction(
        sample["depth"][0], K, sample["depth"][1], sample["K"][1], T21, step=2, rel_tol=0.05
    )
    assert ov > 0.4
    assert bool(sample["has_depth"].all())
    assert (sample["normal"].norm(dim=1) > 0).float().mean() > 0.3


def test_scene_json_with_separate_depth_camera(real_data_dir) -> None:
    # ScanNet-style: 1024x768 colour with K, 640x480 depth with K_depth (fixture generated from TUM frames)
    sc = load_scene(real_data_dir / "kdepth_tum" / "kdepth_0000")
    assert sc.depth_size == (640, 480) and not np.allclose(sc.K, sc.K_depth)
    rgb, depth, K = sc.read("0")
    assert rgb.shape == (480, 640, 3) and depth.shape == (480, 640)
    assert np.allclose(K, sc.K_depth)
    # colour registered to the depth camera: it matches the original TUM colour image on that grid
    tum = load_scene(real_data_dir / "tum_fr3_long_office" / "fr3_long_office_household")
    ref, ref_depth, _ = tum.read("1341847980.786856")
    assert np.array_equal(depth, ref_depth)
    inner = (slice(40, 440), slice(40, 600))  # away from the borders the colour camera does not see
    assert np.abs(rgb[inner].astype(int) - ref[inner]).mean() < 6
    with pytest.raises(DataFormatError):
        sc.read("nope")


def test_scannet_folder_reader(real_data_dir, tmp_path) -> None:
    src = load_scene(real_data_dir / "kdepth_tum" / "kdepth_0000")
    root = tmp_path / "scene0000_00"
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True)
    for fid, f in src.frames.items():
        shutil.copy(f.rgb, root / "color" / f"{fid}.jpg")
        shutil.copy(f.depth, root / "depth" / f"{fid}.png")
        np.savetxt(root / "pose" / f"{fid}.txt", f.T_world_from_cam)
    K4 = np.eye(4)
    K4[:3, :3] = src.K
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", K4)
    K4[:3, :3] = src.K_depth
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", K4)
    sc = load_scannet_folder(root)
    assert sorted(sc.frames) == sorted(src.frames)
    a, b = sc.read("1"), src.read("1")
    assert (
        np.array_equal(a[1], b[1]) and np.allclose(a[2], b[2]) and np.abs(a[0].astype(int) - b[0]).max() <= 1
    )
    refs = compute_pairs(sc, max_gap=2)
    assert len(refs) == 3 and all(r.overlap > 0.8 for r in refs)  # 1–3 mm baselines
    with pytest.raises(DataFormatError):
        load_scannet_folder(tmp_path)


def test_sample_by_overlap_spreads_over_bins(tmp_path) -> None:
    refs = [
        PairRef(tmp_path, str(i), str(i + 1), overlap=o) for i, o in enumerate(np.linspace(0.0, 1.0, 101))
    ]
    got = sample_by_overlap(refs, 10, np.random.default_rng(0), min_overlap=0.1, max_overlap=0.9, bins=5)
    assert len(got) == 10
    ov = np.array([r.overlap for r in got])
    assert ov.min() >= 0.1 and ov.max() <= 0.9
    assert len(np.unique(np.digitize(ov, np.linspace(0.1, 0.9, 6)))) == 5
