"""reconstruct(): poses, primitives, per-view maps at the uploaded resolution, progress, errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from plana3r_core.geometry import chain_poses, invert_pose, make_pose, quat_to_rotmat
from plana3r_core.inputs.photo import load_image
from plana3r_core.inputs.preprocess import plan_geometry, prepare_image
from plana3r_core.model import build_model
from plana3r_core.model.configs import TINY
from plana3r_core.model.plana3r import Plana3R
from plana3r_core.options import ReconstructOptions
from plana3r_core.pipeline import reconstruct

RENDER = None  # the compiled renderer (the production path; built on first use and cached)
NETWORK_ONLY = ReconstructOptions(pose="network", refine=False)  # no two-view stage (tests/twoview/ has it)


@pytest.fixture(scope="module")
def model() -> Plana3R:
    torch.manual_seed(0)
    return build_model("tiny").eval()


@pytest.fixture(scope="module")
def small_images(real_pair_dir: Path) -> tuple[list[np.ndarray], np.ndarray]:
    """The real pair, reduced to 160x120 (keeps the reference renderer fast), and its scaled K."""
    ims = [load_image(p) for p in sorted((real_pair_dir / "rgb").iterdir())]
    K = np.loadtxt(real_pair_dir / "intrinsics.txt")
    s = 160 / ims[0].shape[1]
    small = [np.asarray(Image.fromarray(im).resize((160, 120), Image.Resampling.LANCZOS)) for im in ims]
    Ks = K.copy()
    Ks[:2] *= s
    Ks[:2, 2] += (s - 1) / 2  # exact pixel-centre mapping of the resize
    return small, Ks


def _rotation(axis: list[float], angle: float) -> torch.Tensor:
    a = torch.tensor(axis, dtype=torch.float64)
    a = a / a.norm()
    return quat_to_rotmat(torch.cat([torch.tensor([np.cos(angle / 2)]), np.sin(angle / 2) * a]))


def test_chain_poses_known_transforms() -> None:
    T12 = make_pose(_rotation([0, 1, 0], 0.3), torch.tensor([0.5, 0.0, 0.1], dtype=torch.float64))
    T23 = make_pose(_rotation([1, 0, 0.2], -0.2), torch.tensor([0.0, -0.2, 0.4], dtype=torch.float64))
    T34 = make_pose(_rotation([0, 0, 1], 1.0), torch.tensor([0.1, 0.1, 0.1], dtype=torch.float64))
    chain = chain_poses([T12, T23, T34])
    assert len(chain) == 4
    torch.testing.assert_close(chain[0], torch.eye(4, dtype=torch.float64))
    torch.testing.assert_close(chain[2], T12 @ T23)
    # a point fixed in camera 4 lands at the same camera-1 location either way
    X4 = torch.tensor([0.2, -0.1, 2.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(chain[3] @ X4, T12 @ (T23 @ (T34 @ X4)))
    torch.testing.assert_close(invert_pose(chain[3]) @ chain[3], torch.eye(4, dtype=torch.float64))


def test_reconstruct_pair(model: Plana3R, small_images) -> None:
    images, K = small_images
    calls: list[tuple[str, float]] = []
    recon = reconstruct(images, [K, K], model, ReconstructOptions(), lambda s, f: calls.append((s, f)),
                        render_backend=RENDER)  # fmt: skip
    assert recon.model == "tiny"
    assert len(recon.views) == 2
    np.testing.assert_allclose(recon.views[0].T_1_from_k, np.eye(4))
    for k, view in enumerate(recon.views):
        assert (view.height, view.width) == (120, 160)
        assert view.depth.shape == (120, 160) and view.depth.dtype == np.float32
        assert view.normal.shape == (120, 160, 3) and view.alpha.shape == (120, 160)
        np.testing.assert_allclose(view.K, K)  # the given K, in uploaded pixels
        assert view.image is images[k]
        covered = view.alpha > 0.99
        assert covered.mean() > 0.3
        assert (view.depth[covered] > 0.1).all() and (view.depth[covered] < 10.01).all()
        norms = np.linalg.norm(view.normal[covered], axis=-1)  # sum of w * n: < 1 where normals blend
        assert norms.max() <= 1.0001 and np.median(norms) > 0.99
        vv, uu = np.mgrid[0:120, 0:160]
        rays = np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(K).T
        facing = (view.normal * rays).sum(-1)[covered & (np.linalg.norm(view.normal, axis=-1) > 0.999)]
        assert (facing < 1e-6).all()  # one-sided: only camera-facing primitives are drawn
        # 160x120 is enlarged to 256x192 (12x16 low cells): between hw and 4hw primitives per view
        assert 192 <= view.num_primitives <= 768
        pid = view.extras["prim_id"]
        assert (recon.primitives.view[pid[pid >= 0]] == k).all()  # each view renders its own primitives
    R = recon.views[1].T_1_from_k[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    assert len(recon.primitives) == sum(v.num_primitives for v in recon.views)
    assert recon.primitives.frame == 0
    for name in ("preprocess", "encode", "decode", "heads", "render"):
        assert recon.timings_ms[name] >= 0
    stages = [s for s, _ in calls]
    order = ["preprocess", "encode", "decode", "primitives"]
    assert [s for s in dict.fromkeys(stages) if s in order] == order
    for stage in order:
        fr = [f for s, f in calls if s == stage]
        assert fr == sorted(fr) and fr[-1] == 1.0


def test_fronto_parallel_plane_maps_back_exactly(small_images) -> None:
    """Every primitive at z = 2 m facing the camera: view 1's rendered depth is 2 m over the whole image."""
    torch.manual_seed(0)
    model = Plana3R(dataclasses.replace(TINY, canonical_focal=None)).eval()  # heads metric as they are
    ph = model.plane_head
    with torch.no_grad():
        for layer, bias in (
            (ph.mlp_center_depth[2], [2.0]),
            (ph.mlp_radii[2], [0.3, 0.3]),
            (ph.mlp_rot[1], [0, 1, 0, 0]),
        ):
            layer.weight.zero_()
            layer.bias.copy_(torch.tensor(bias, dtype=torch.float32))
    images, K = small_images
    recon = reconstruct(images, [K, K], model, NETWORK_ONLY, render_backend=RENDER)
    view = recon.views[0]
    covered = view.alpha > 0.99
    assert covered.mean() > 0.95
    np.testing.assert_allclose(view.depth[covered], 2.0, atol=1e-4)
    facing_camera = np.broadcast_to([0.0, 0.0, -1.0], view.normal[covered].shape)
    np.testing.assert_allclose(view.normal[covered], facing_camera, atol=1e-5)
    # constant normals: HPPA splits nothing, so exactly the 12x16 low-res grid (256x192 network image)
    assert view.num_primitives == 192
    # the primitive of low cell (j, i) is on the ray of network pixel (16 i, 16 j) -> uploaded pixel via A^-1
    g = plan_geometry(120, 160, TINY.long_side)
    first = recon.primitives.select(recon.primitives.view == 0)
    j, i = first.cell[13].tolist()
    c = first.centers[13].double().numpy()
    uv = (view.K @ c)[:2] / c[2]
    np.testing.assert_allclose(uv, g.pixels_to_uploaded(np.array([16.0 * i, 16.0 * j])), atol=1e-3)


def test_reconstruct_matches_direct_forward(model: Plana3R, small_images) -> None:
    """Three views: T_1_from_3 is the chain of the two pair poses the network predicts."""
    images, K = small_images
    third = np.ascontiguousarray(images[1][:, ::-1])
    recon = reconstruct([images[0], images[1], third], [K, K, K], model, NETWORK_ONLY, render_backend=RENDER)
    g = plan_geometry(120, 160, TINY.long_side)
    K_net = torch.from_numpy(g.intrinsics_to_network(K)).float()[None]
    t = [prepare_image(im, TINY.long_side)[0][None] for im in (images[0], images[1], third)]
    with torch.no_grad():
        T12 = model(t[0], t[1], K_net, K_net)["pose"]["T_1_from_2"][0].double()
        T23 = model(t[1], t[2], K_net, K_net)["pose"]["T_1_from_2"][0].double()
    np.testing.assert_allclose(recon.views[1].T_1_from_k, T12.numpy(), atol=1e-5)
    np.testing.assert_allclose(recon.views[2].T_1_from_k, (T12 @ T23).numpy(), atol=1e-5)
    assert [int((recon.primitives.view == k).sum()) for k in range(3)] == [
        v.num_primitives for v in recon.views
    ]


def test_single_image_and_determinism(model: Plana3R, small_images) -> None:
    images, K = small_images
    a = reconstruct([images[0]], [K], model, render_backend=RENDER)
    b = reconstruct([images[0]], [K], model, render_backend=RENDER)
    assert len(a.views) == 1
    np.testing.assert_array_equal(a.views[0].T_1_from_k, np.eye(4))
    assert (a.primitives.view == 0).all() and len(a.primitives) == a.views[0].num_primitives
    np.testing.assert_array_equal(a.views[0].depth, b.views[0].depth)
    torch.testing.assert_close(a.primitives.centers, b.primitives.centers, rtol=0, atol=0)
    a.primitives.centers[0] += 1.0  # ordinary tensors (not inference-mode ones): callers may edit them
    assert not torch.equal(a.primitives.centers, b.primitives.centers)


def test_views_of_different_sizes(model: Plana3R, small_images) -> None:
    """A landscape and an odd-sized portrait view in one job: each keeps its own network grid and K."""
    images, K = small_images
    portrait = np.ascontiguousarray(images[1][:, 30:121])  # 91 x 120 (W x H)
    K2 = K.copy()
    K2[0, 2] -= 30
    recon = reconstruct([images[0], portrait], [K, K2], model, render_backend=RENDER)
    v0, v1 = recon.views
    assert (v1.height, v1.width) == (120, 91) and v1.depth.shape == (120, 91)
    np.testing.assert_allclose(v1.K, K2)
    h, w = plan_geometry(120, 91, TINY.long_side).network_size
    assert (h, w) == v1.extras["network_size"] and h > w  # portrait stays portrait
    assert (h // 16) * (w // 16) <= v1.num_primitives <= 4 * (h // 16) * (w // 16)


def test_fov_model_without_intrinsics(small_images) -> None:
    torch.manual_seed(0)
    fov_cfg = dataclasses.replace(TINY, name="tiny-fov", predicts_fov=True, canonical_focal=None)
    fov_model = Plana3R(fov_cfg).eval()
    images, _ = small_images
    recon = reconstruct(images, None, fov_model, ReconstructOptions(model="tiny-fov"), render_backend=RENDER)
    g = plan_geometry(120, 160, TINY.long_side)
    for view in recon.views:
        K_net = view.extras["K_network"]
        h, w = g.network_size
        assert K_net[0, 2] == pytest.approx(w / 2) and K_net[1, 2] == pytest.approx(h / 2)
        np.testing.assert_allclose(view.K, g.intrinsics_to_uploaded(K_net))
        # the network-image centre maps back to the uploaded pixel at the centre of the crop
        np.testing.assert_allclose(view.K[:2, 2], g.pixels_to_uploaded(np.array([w / 2, h / 2])))


def test_prior_without_intrinsics(model: Plana3R, small_images) -> None:
    """A model that needs K and got none uses the prior (a 26 mm-equivalent camera: 26 x the diagonal /
    43.27, centred), flagged per view."""
    images, K = small_images
    recon = reconstruct(images, None, model, render_backend=RENDER)
    h, w = images[0].shape[:2]
    f = 26.0 * np.hypot(w, h) / 43.27
    for view in recon.views:
        assert view.extras["intrinsics_source"] == "prior"
        np.testing.assert_allclose(view.K, [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    given = reconstruct(images, [K, K], model, render_backend=RENDER, intrinsics_source=["exif", "given"])
    assert [v.extras["intrinsics_source"] for v in given.views] == ["exif", "given"]
    with pytest.raises(ValueError, match="intrinsics_source"):
        reconstruct(images, [K, K], model, intrinsics_source=["network", "given"])


def test_bad_inputs(model: Plana3R, small_images) -> None:
    images, K = small_images
    with pytest.raises(ValueError, match="one 3x3 K per image"):
        reconstruct(images, [K], model)
    with pytest.raises(ValueError, match="uint8"):
        reconstruct([images[0].astype(np.float32)], [K], model)
    with pytest.raises(ValueError, match="at least one image"):
        reconstruct([], [], model)
    with pytest.raises(ValueError, match="outside"):
        reconstruct(images, [K, np.array([[100.0, 0, 500], [0, 100, 60], [0, 0, 1]])], model)
