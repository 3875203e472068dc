"""Real-photo textures of the synthetic rooms (plana3r_core/data/phototex.py, issue 17)."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch
from PIL import Image

from plana3r_core.data import generate_pair
from plana3r_core.data.phototex import PATCH, PhotoBank, _mirror, assign_photo_textures, photo_bank
from plana3r_core.data.scene import generate_scene
from plana3r_core.data.synthetic import SyntheticConfig


def _frames(n: int = 3, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    # smooth random images (so that JPEG round trips stay close)
    small = torch.rand(n, 3, 12, 16, generator=g)
    return list(torch.nn.functional.interpolate(small, size=(120, 160), mode="bilinear").clamp(0, 1))


@pytest.fixture(scope="module")
def pack(tmp_path_factory) -> str:
    """A minimal .npz with the keys of a packed real split that PhotoBank.from_pack reads."""
    jpegs = []
    for f in _frames(4):
        buf = io.BytesIO()
        arr = (f.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        Image.fromarray(arr).save(buf, format="JPEG", quality=95)
        jpegs.append(np.frombuffer(buf.getvalue(), np.uint8))
    path = tmp_path_factory.mktemp("pack") / "real-train.npz"
    depth_mm = np.stack([np.full((120, 160), 1000 * (i + 1), np.uint16) for i in range(4)])
    depth_mm[3] = 0  # a frame without depth (TUM's RGB-only frames)
    K = np.tile(np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]]), (4, 1, 1))
    np.savez_compressed(
        path, jpeg=np.concatenate(jpegs), jpeg_offsets=np.cumsum([0] + [len(j) for j in jpegs]),
        depth_mm=depth_mm, K=K,
    )  # fmt: skip
    return str(path)


def test_bank_is_a_deterministic_function_of_the_frames():
    a = PhotoBank.from_frames(_frames())
    b = PhotoBank.from_frames(_frames())
    assert a.patches.dtype == torch.uint8 and a.patches.shape == (3 * 8, 3, PATCH, PATCH)
    assert torch.equal(a.patches, b.patches)
    assert not torch.equal(a.patches, PhotoBank.from_frames(_frames(seed=1)).patches)
    with pytest.raises(ValueError):
        PhotoBank.from_frames([])


def test_lookup_is_the_patch_at_pixel_centres_and_mirrors_outside():
    bank = PhotoBank.from_frames(_frames(1))
    S = PATCH
    idx = torch.tensor([5, 5, 5])
    u = torch.tensor([0.0, 3 / (S - 1), 1.0])
    v = torch.tensor([0.0, 7 / (S - 1), 1.0])
    got = bank.lookup(idx, u, v)
    p = bank.patches[5].float() / 255
    want = torch.stack([p[:, 0, 0], p[:, 7, 3], p[:, S - 1, S - 1]])
    assert torch.allclose(got, want, atol=1e-5)
    # mirrored repeat: u and 2 − u (and u + 2) give the same colour: seamless tiles
    t = torch.linspace(-3, 3, 50)
    assert torch.allclose(_mirror(t), _mirror(2 - t), atol=1e-6)
    assert torch.allclose(_mirror(t), _mirror(t + 2), atol=1e-6)
    assert float(_mirror(t).min()) >= 0 and float(_mirror(t).max()) <= 1


def test_photo_rooms_keep_the_exact_geometry_and_change_only_the_colours(pack):
    plain = SyntheticConfig()
    photo = dataclasses.replace(plain, photo_textures=pack, photo_fraction=1.0)
    changed = 0
    for seed in (3, 11):
        a, b = generate_pair(seed, plain), generate_pair(seed, photo)
        for k in ("depth", "normal", "plane_id", "K", "T_1_from_2"):
            assert torch.equal(a[k], b[k]), k
        changed += float((a["rgb"] - b["rgb"]).abs().mean() > 0.02)
        # deterministic with photos too
        assert torch.equal(b["rgb"], generate_pair(seed, photo)["rgb"])
    assert changed == 2
    # photo_fraction 0 or no pack: the rooms of before, bit for bit
    off = dataclasses.replace(photo, photo_fraction=0.0)
    assert torch.equal(generate_pair(3, off)["rgb"], generate_pair(3, plain)["rgb"])


def test_both_views_see_the_same_photo_on_a_surface(pack):
    """Textures are anchored to the surface: a view-1 pixel and its reprojection in view 2 agree in colour
    (up to the per-view exposure / noise), on photo-textured rooms as on procedural ones."""
    cfg = dataclasses.replace(SyntheticConfig(), photo_textures=pack, photo_fraction=1.0)
    s = generate_pair(5, cfg)
    d1, K1, K2 = s["depth"][0].double(), s["K"][0].double(), s["K"][1].double()
    H, W = d1.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    X = torch.stack([(u - K1[0, 2]) / K1[0, 0] * d1, (v - K1[1, 2]) / K1[1, 1] * d1, d1], -1)
    T21 = torch.linalg.inv(s["T_1_from_2"].double())
    Y = X @ T21[:3, :3].T + T21[:3, 3]
    pu = (K2[0, 0] * Y[..., 0] / Y[..., 2] + K2[0, 2]).round().long()
    pv = (K2[1, 1] * Y[..., 1] / Y[..., 2] + K2[1, 2]).round().long()
    ok = (Y[..., 2] > 0.1) & (pu >= 0) & (pu < W) & (pv >= 0) & (pv < H)
    d2 = s["depth"][1][pv.clamp(0, H - 1), pu.clamp(0, W - 1)].double()
    ok &= (d2 - Y[..., 2]).abs() < 0.01 * Y[..., 2]
    assert int(ok.sum()) > 500
    g1 = s["rgb"][0].mean(0)[ok]
    g2 = s["rgb"][1].mean(0)[pv[ok], pu[ok]]
    corr = torch.corrcoef(torch.stack([g1, g2.to(g1)]))[0, 1]
    assert corr > 0.6


def test_photo_bank_from_a_pack_is_cached_per_process(pack):
    a = photo_bank(pack)
    assert a is photo_bank(pack)
    assert len(a) == 4 * 8 and a.size == PATCH


def test_patch_widths_are_the_crops_metric_size(pack):
    """A patch's width in metres is its crop side × the crop's median depth / fx; NaN without depth."""
    bank = PhotoBank.from_pack(pack)
    m = bank.metres.reshape(4, -1)  # CROPS_PER_FRAME patches per frame, frame by frame
    assert np.isnan(m[3]).all()
    for f in range(3):
        side = m[f] * 150.0 / (f + 1)  # depth (f + 1) m, fx 150 px
        assert np.allclose(side, np.round(side), atol=1e-6)  # an integer number of pixels
        assert (side >= 0.3 * 120 - 1).all() and (side <= 120).all()  # CROP_FRACTION of the short side
    assert np.isnan(PhotoBank.from_frames(_frames()).metres).all()  # no depth given: widths unknown


def test_metric_rooms_print_each_patch_at_its_width(pack):
    bank = PhotoBank.from_pack(pack)
    scene = generate_scene(np.random.default_rng(2))
    out = assign_photo_textures(scene, len(bank), np.random.default_rng(0), 1.0, bank.metres)
    patch, tile = out.photo[:, 0].astype(int), out.photo[:, 1]
    assert (patch >= 0).all()
    assert np.isfinite(bank.metres[patch]).all()  # patches of unknown width are never drawn
    assert np.array_equal(tile, bank.metres[patch])
    # the default sizing spans the rectangle instead, at most MAX_TILE_M
    plain = assign_photo_textures(scene, len(bank), np.random.default_rng(0), 1.0)
    assert (plain.photo[:, 1] <= 2.5).all() and not np.array_equal(plain.photo[:, 1], tile)
    with pytest.raises(ValueError, match="known width"):
        assign_photo_textures(scene, len(bank), np.random.default_rng(0), 1.0, np.full(len(bank), np.nan))
    # through the generator: the same geometry, other colours
    cfg = dataclasses.replace(SyntheticConfig(), photo_textures=pack, photo_fraction=1.0)
    a, b = generate_pair(3, cfg), generate_pair(3, dataclasses.replace(cfg, photo_metric=True))
    assert torch.equal(a["depth"], b["depth"]) and (a["rgb"] - b["rgb"]).abs().mean() > 0.01


def test_train_option_photo_metric(tmp_path, pack):
    import argparse

    from plana3r_core.train.command import config_from_args, configure

    def cfg(*extra: str):
        parser = argparse.ArgumentParser()
        configure(parser)
        return config_from_args(parser.parse_args(["--out", str(tmp_path), *extra])).data

    assert not cfg("--photo-textures", pack).photo_metric
    assert cfg("--photo-textures", pack, "--photo-metric").photo_metric
    with pytest.raises(ValueError, match="needs --photo-textures"):
        cfg("--photo-metric")
