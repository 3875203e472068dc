"""Network outputs: shapes, ranges, primitive counts, the pixel-centre convention, HPPA, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from plana3r_core.geometry import grid_rays, make_pose, quat_normalize, quat_to_rotmat
from plana3r_core.model import build_model
from plana3r_core.model.configs import PLANA3R_V1, PLANA3R_V2, TINY, Plana3RConfig
from plana3r_core.model.hppa import boundary_mask, normal_gradient_magnitude, select_primitives
from plana3r_core.model.plana3r import Plana3R
from plana3r_core.primitives import LEVEL_HIGH, LEVEL_LOW

H, W = 64, 96  # 4 x 6 tokens
h, w = H // 16, W // 16


@pytest.fixture(scope="module")
def tiny() -> Plana3R:
    torch.manual_seed(0)
    return build_model("tiny").eval()


@pytest.fixture(scope="module")
def tiny_fov() -> Plana3R:
    torch.manual_seed(0)
    return Plana3R(dataclasses.replace(TINY, name="tiny-fov", predicts_fov=True, canonical_focal=None)).eval()


def _inputs(B: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    img1 = torch.rand(B, 3, H, W, generator=g) * 2 - 1
    img2 = torch.rand(B, 3, H, W, generator=g) * 2 - 1
    K = torch.tensor([[70.0, 0, 40.0], [0, 65.0, 30.0], [0, 0, 1]]).expand(B, 3, 3)
    return img1, img2, K


def test_output_shapes_and_ranges(tiny: Plana3R) -> None:
    img1, img2, K = _inputs()
    with torch.no_grad():
        out = tiny(img1, img2, K, K)
    pose = out["pose"]
    assert pose["quat_raw"].shape == (2, 4) and pose["t"].shape == (2, 3)
    torch.testing.assert_close(pose["quat"].norm(dim=-1), torch.ones(2))
    R = pose["T_1_from_2"][:, :3, :3]
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-5, rtol=0)
    for v, view in enumerate(out["views"]):
        assert view["boundary"].shape == (2, h, w) and view["boundary"].dtype == torch.bool
        for level, (gh, gw) in (("low", (h, w)), ("high", (2 * h, 2 * w))):
            d = view[level]
            assert d["depth"].shape == (2, gh, gw)
            assert d["radii"].shape == (2, gh, gw, 2)
            for key in ("quat_raw", "quat"):
                assert d[key].shape == (2, gh, gw, 4)
            for key in ("normal", "normal_cam", "center", "center_cam"):
                assert d[key].shape == (2, gh, gw, 3)
            assert d["depth"].min() >= 0.2 and d["depth"].max() <= 10.0
            assert d["depth_raw"].min() >= 0  # ReLU output
            assert d["radii"].min() >= 1e-3
            torch.testing.assert_close(d["quat"].norm(dim=-1), torch.ones(2, gh, gw))
            torch.testing.assert_close(d["normal_cam"].norm(dim=-1), torch.ones(2, gh, gw))
            torch.testing.assert_close(d["center_cam"][..., 2], d["depth"])  # depth is camera z
        for b, prims in enumerate(view["primitives"]):
            n_split = int(view["boundary"][b].sum())
            assert len(prims) == h * w - n_split + 4 * n_split
            assert h * w <= len(prims) <= 4 * h * w
            assert (prims.view == v).all() and prims.frame == 0
        assert "fov" not in view


def test_v1_needs_intrinsics(tiny: Plana3R) -> None:
    img1, img2, _ = _inputs(1)
    with pytest.raises(ValueError, match="intrinsics are required"):
        tiny(img1, img2)


def test_fov_model(tiny_fov: Plana3R) -> None:
    img1, img2, K = _inputs(1)
    with torch.no_grad():
        out = tiny_fov(img1, img2)  # no intrinsics: the predicted FoV gives K
        given = tiny_fov(img1, img2, K, K)
    for view in out["views"]:
        fov_h, fov_w = view["fov"][0]
        Kp = view["K"][0]
        torch.testing.assert_close(Kp[0, 2], torch.tensor(W / 2))
        torch.testing.assert_close(Kp[1, 2], torch.tensor(H / 2))
        torch.testing.assert_close(Kp[1, 1], (H / 2) / torch.tan(fov_h / 2))
        torch.testing.assert_close(Kp[0, 0], (W / 2) / torch.tan(fov_w / 2))
        assert view["pts3d"].shape == (1, H, W, 3) and view["conf"].shape == (1, H, W)
        assert view["conf"].min() >= 1 and view["pts3d"].abs().max() <= 100
    torch.testing.assert_close(given["views"][0]["K"], K)


def _constant_plane_head(model: Plana3R, depth: float, quat: list[float], radii: tuple[float, float]) -> None:
    """Make the plane head output constants (zero last-layer weights, chosen biases)."""
    ph = model.plane_head
    with torch.no_grad():
        for layer, bias in (
            (ph.mlp_center_depth[2], [depth]),
            (ph.mlp_radii[2], list(radii)),
            (ph.mlp_rot[1], quat),
        ):
            layer.weight.zero_()
            layer.bias.copy_(torch.tensor(bias))


def test_pixel_centre_convention_hand_made() -> None:
    # Asymmetric K and H != W, so a transposed grid or a +s/2 offset changes the numbers.
    K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 80.0, 20.0], [0.0, 0.0, 1.0]]])
    rays = grid_rays(K, 2, 3, stride=16)
    # cell (row j=1, column i=2) looks through full-resolution pixel (u, v) = (32, 16), its top-left pixel
    torch.testing.assert_close(rays[0, 1, 2], torch.tensor([(32 - 50) / 100, (16 - 20) / 80, 1.0]))
    torch.testing.assert_close(rays[0, 0, 0], torch.tensor([-0.5, -0.25, 1.0]))
    torch.testing.assert_close(
        grid_rays(K, 4, 6, stride=8)[0, 3, 5], torch.tensor([(40 - 50) / 100, (24 - 20) / 80, 1.0])
    )


def test_centres_orientations_and_pose_hand_made() -> None:
    torch.manual_seed(0)
    model = build_model("tiny").eval()
    q = [0.9, 0.1, -0.3, 0.2]
    _constant_plane_head(model, depth=2.5, quat=q, radii=(0.3, 0.1))
    img1, img2, K = _inputs(1)
    K2 = torch.tensor([[[90.0, 0, 44.0], [0, 60.0, 33.0], [0, 0, 1]]])
    R = quat_to_rotmat(torch.tensor([0.8, 0.2, 0.5, -0.1]))
    T = make_pose(R, torch.tensor([0.4, -0.2, 1.1]))[None]
    with torch.no_grad():
        out = model(img1, img2, K, K2, T_1_from_2=T)
    # the heads' canonical camera (focal TINY.canonical_focal) brought to this pair's focal lengths
    f = ((70.0 + 65.0) / 2 * (90.0 + 60.0) / 2) ** 0.5 / TINY.canonical_focal
    qn = quat_normalize(torch.tensor(q))
    n_pair = quat_to_rotmat(qn)[:, 2]
    for level, s in (("low", 16), ("high", 8)):
        v1, v2 = out["views"][0][level], out["views"][1][level]
        j, i = 1, 2
        # view 1: centre = 2.5 * ray through (s*i, s*j); no pose
        expected1 = 2.5 * f * torch.tensor([(s * i - 40.0) / 70.0, (s * j - 30.0) / 65.0, 1.0])
        torch.testing.assert_close(v1["center"][0, j, i], expected1)
        torch.testing.assert_close(v1["center_cam"][0, j, i], expected1)
        # view 2: centre from view 2's own ray (K2), moved by the pose
        c2 = 2.5 * f * torch.tensor([(s * i - 44.0) / 90.0, (s * j - 33.0) / 60.0, 1.0])
        torch.testing.assert_close(v2["center_cam"][0, j, i], c2)
        torch.testing.assert_close(v2["center"][0, j, i], R @ c2 + T[0, :3, 3])
        # view-2 orientation is used as predicted (already in the pair frame); camera-frame normal = R^T n
        torch.testing.assert_close(v2["quat"][0, j, i], qn)
        torch.testing.assert_close(v2["normal"][0, j, i], n_pair)
        torch.testing.assert_close(v2["normal_cam"][0, j, i], R.T @ n_pair)
        torch.testing.assert_close(v1["normal_cam"][0, j, i], n_pair)
        torch.testing.assert_close(v1["radii"][0, j, i], f * torch.tensor([0.3, 0.1]))
    # constant normals: no HPPA split, so exactly the low-res primitives
    assert not out["views"][0]["boundary"].any()
    assert len(out["views"][0]["primitives"][0]) == h * w


def test_depth_clamp_and_warmup() -> None:
    torch.manual_seed(0)
    model = build_model("tiny").eval()
    _constant_plane_head(model, depth=0.05, quat=[1, 0, 0, 0], radii=(0.0, 0.0))
    img1, img2, K = _inputs(1)
    with torch.no_grad():
        clamped = model(img1, img2, K, K)["views"][0]["low"]
        warm = model(img1, img2, K, K, clamp_depth=False)["views"][0]["low"]
    assert torch.allclose(clamped["depth"], torch.tensor(0.2))
    assert torch.allclose(warm["depth"], torch.tensor(0.05 * 67.5 / TINY.canonical_focal))
    assert torch.allclose(clamped["radii"], torch.tensor(1e-3))


def test_canonical_focal_scales_the_scene() -> None:
    """The heads predict a canonical camera's scene: a pair photographed with twice the focal length (the same
    pixels) gets twice the depths, half-extents and translation, and the same orientations and pixels."""
    torch.manual_seed(0)
    model = build_model("tiny").eval()
    img1, img2, K = _inputs(1)
    K2x = K.clone()
    K2x[:, 0, 0] *= 2
    K2x[:, 1, 1] *= 2
    with torch.no_grad():
        a = model(img1, img2, K, K, clamp_depth=False)
        b = model(img1, img2, K2x, K2x, clamp_depth=False)
    torch.testing.assert_close(model.focal_scale(K, K), torch.tensor([67.5 / TINY.canonical_focal]))
    torch.testing.assert_close(b["pose"]["t"], 2 * a["pose"]["t"])
    torch.testing.assert_close(b["pose"]["quat"], a["pose"]["quat"])
    for v in range(2):
        la, lb = a["views"][v]["low"], b["views"][v]["low"]
        torch.testing.assert_close(lb["depth"], 2 * la["depth"])
        # twice as far along rays of twice the focal length: the same lateral offsets, so the same pixels
        torch.testing.assert_close(lb["center_cam"][..., 2], 2 * la["center_cam"][..., 2])
        torch.testing.assert_close(lb["center_cam"][..., :2], la["center_cam"][..., :2])
        ra, rb = a["views"][v]["low"]["radii"], b["views"][v]["low"]["radii"]
        free = ra > TINY.radius_min  # not held at the lower clamp
        assert free.any()
        torch.testing.assert_close(rb[free], 2 * ra[free])
        torch.testing.assert_close(b["views"][v]["high"]["normal"], a["views"][v]["high"]["normal"])
    # the published layouts predict metric depth as it is
    assert PLANA3R_V1.canonical_focal is None and PLANA3R_V2.canonical_focal is None
    metric = Plana3R(dataclasses.replace(TINY, name="tiny-metric", canonical_focal=None)).eval()
    assert metric.focal_scale(K, K) is None
    with pytest.raises(ValueError, match="canonical_focal"):
        dataclasses.replace(TINY, name="bad", predicts_fov=True)


def test_hppa_hand_made() -> None:
    # 4 x 6 normal map: columns 0-2 face -z, columns 3-5 face +x.  torch.gradient (central differences):
    # columns 2 and 3 see a difference of 1 / 2 in two channels -> magnitude 0.5 + 0.5 = 1.0 > 0.5.
    n = torch.zeros(1, 4, 6, 3)
    n[..., :3, 2] = -1
    n[..., 3:, 0] = 1
    mag = normal_gradient_magnitude(n)
    expected = torch.zeros(1, 4, 6)
    expected[..., 2:4] = 1.0
    torch.testing.assert_close(mag, expected)
    mask = boundary_mask(n, 0.5)
    assert mask[0].nonzero()[:, 1].unique().tolist() == [2, 3]
    # same as numpy's gradient definition (one-sided at the borders) on random data
    r = torch.randn(1, 5, 7, 3, dtype=torch.float64)
    gy, gx = np.gradient(r[0].numpy(), axis=(0, 1))
    torch.testing.assert_close(
        normal_gradient_magnitude(r)[0], torch.from_numpy(np.sqrt(gx**2 + gy**2).sum(-1))
    )
    # selection: unsplit low cells + the 4 children of every split cell
    low = {
        "center": torch.randn(4, 6, 3),
        "quat": quat_normalize(torch.randn(4, 6, 4)),
        "radii": torch.rand(4, 6, 2),
    }
    high = {
        "center": torch.randn(8, 12, 3),
        "quat": quat_normalize(torch.randn(8, 12, 4)),
        "radii": torch.rand(8, 12, 2),
    }
    prims = select_primitives(low, high, mask[0], view=1)
    assert len(prims) == 24 - 8 + 4 * 8
    lows, highs = prims.level == LEVEL_LOW, prims.level == LEVEL_HIGH
    assert lows.sum() == 16 and highs.sum() == 32
    assert (prims.level[:16] == LEVEL_LOW).all()  # order: [kept low, selected high]
    assert set(prims.cell[highs][:, 1].tolist()) == {4, 5, 6, 7}  # children of low columns 2, 3
    j, i = prims.cell[highs][0].tolist()
    torch.testing.assert_close(prims.centers[highs][0], high["center"][j, i])
    assert (prims.view == 1).all()


def test_determinism_and_batch_independence(tiny: Plana3R) -> None:
    img1, img2, K = _inputs(2, seed=3)
    with torch.no_grad():
        a = tiny(img1, img2, K, K)
        b = tiny(img1, img2, K, K)
        single = tiny(img1[1:], img2[1:], K[1:], K[1:])
    torch.testing.assert_close(
        a["views"][1]["high"]["center"], b["views"][1]["high"]["center"], rtol=0, atol=0
    )
    torch.testing.assert_close(a["pose"]["quat_raw"], b["pose"]["quat_raw"], rtol=0, atol=0)
    torch.testing.assert_close(
        a["views"][1]["high"]["center"][1:], single["views"][1]["high"]["center"], rtol=1e-4, atol=1e-5
    )  # different batch -> different BLAS blocking only


def test_gradients_reach_every_used_head(tiny: Plana3R) -> None:
    img1, img2, K = _inputs(1)
    model = tiny.train()
    try:
        out = model(img1, img2, K, K)
        loss = out["pose"]["quat_raw"].sum() + out["pose"]["t"].sum()
        for view in out["views"]:
            p = view["primitives"][0]
            loss = loss + p.centers.sum() + p.radii.sum() + p.quats.sum() + view["high"]["depth_raw"].sum()
        loss.backward()
        for name in (
            "encoder.patch_embed.proj.weight",
            "encoder.dec_blocks2.0.cross_attn.projq.weight",
            "upsample_head.conv_trans1.weight",
            "plane_head.mlp_rot.0.weight",
            "camera_head.fc_trans.weight",
        ):
            grad = dict(model.named_parameters())[name].grad
            assert grad is not None and grad.abs().sum() > 0, name
    finally:
        model.zero_grad(set_to_none=True)
        model.eval()


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="divisible"):
        Plana3RConfig(name="bad", encoder=dataclasses.replace(TINY.encoder, num_heads=5))


def _rope_1d_naive(x: torch.Tensor, pos: torch.Tensor, base: float) -> torch.Tensor:
    """Textbook 1-D RoPE, rotate-half convention: channel i pairs with i + D/2, angle p * base^(-2i/D)."""
    D = x.shape[-1]
    freqs = base ** (-torch.arange(0, D // 2, dtype=torch.float64) * 2 / D)
    ang = pos[..., None].double() * freqs  # [B, N, D/2]
    c, s = ang.cos()[:, None], ang.sin()[:, None]
    a, b = x[..., : D // 2].double(), x[..., D // 2 :].double()
    return torch.cat([a * c - b * s, b * c + a * s], dim=-1)


def test_rope2d_matches_textbook_definition() -> None:
    from plana3r_core.model.rope import RoPE2D, patch_positions

    rope = RoPE2D(100.0)
    pos = patch_positions(3, 5, batch=2, device="cpu")
    x = torch.randn(2, 4, 15, 64, dtype=torch.float64)
    got = rope(x, pos)
    expected = torch.cat([_rope_1d_naive(x[..., :32], pos[..., 0], 100.0),
                          _rope_1d_naive(x[..., 32:], pos[..., 1], 100.0)], dim=-1)  # fmt: skip
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)  # tables are computed in float32
    # attention logits depend only on relative positions: shifting every position changes nothing
    q, k = torch.randn(2, 1, 15, 64), torch.randn(2, 1, 15, 64)
    logits = rope(q, pos) @ rope(k, pos).transpose(-1, -2)
    shifted = rope(q, pos + 7) @ rope(k, pos + 7).transpose(-1, -2)
    torch.testing.assert_close(logits, shifted, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="divisible by 4"):
        rope(torch.randn(1, 1, 15, 6), pos[:1])


def test_bf16_backbone_close_to_fp32(tiny: Plana3R) -> None:
    img1, img2, K = _inputs(1, seed=5)
    with torch.no_grad():
        ref = tiny(img1, img2, K, K)
        tiny.backbone_autocast = torch.bfloat16
        try:
            fast = tiny(img1, img2, K, K)
        finally:
            tiny.backbone_autocast = None
    for key in ("depth", "center", "quat"):
        a, b = ref["views"][1]["high"][key], fast["views"][1]["high"][key]
        assert b.dtype == torch.float32
        # bf16 has ~3 significant digits: typical deviations well under 1 %, the worst few (a quaternion
        # component after normalisation) a few % (0.052 on an AVX-512 CPU, whose bf16 kernels round
        # differently from AVX2's); a broken autocast is off by far more
        scale = max(1.0, float(a.abs().max()))
        assert (a - b).abs().median() < 0.01 * scale, key
        assert (a - b).abs().max() < 0.1 * scale, key
    assert not torch.equal(ref["pose"]["t"], fast["pose"]["t"])  # autocast really ran
