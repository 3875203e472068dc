"""Test-time plane refinement: on a rendered textured room (the data generator's photos, depth and normals)
with the true pose, primitives whose depths were disturbed move back towards the true surfaces."""

from __future__ import annotations

import numpy as np
import torch

from plana3r_core.geometry import invert_pose, rotmat_to_quat
from plana3r_core.metrics import depth_metrics
from plana3r_core.primitives import Primitives
from plana3r_core.render import render_primitives
from plana3r_core.twoview.refine import RefineView, photometric_error, refine_pair

STRIDE = 8


def _primitives(depth: np.ndarray, normal: np.ndarray, K: np.ndarray, view: int) -> Primitives:
    """One camera-facing square per STRIDE x STRIDE cell, on the true surface at the cell centre."""
    H, W = depth.shape
    v, u = np.mgrid[STRIDE // 2 : H : STRIDE, STRIDE // 2 : W : STRIDE].reshape(2, -1)
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], -1)
    c = ray * depth[v, u][:, None]
    n = normal[v, u]
    n = np.where(((n * ray).sum(-1) > 0)[:, None], -n, n)  # facing the camera
    ax = np.cross([0.0, 1.0, 0.0], n)
    ax = np.where((np.linalg.norm(ax, axis=-1) < 0.3)[:, None], np.cross([1.0, 0.0, 0.0], n), ax)
    ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
    ay = np.cross(n, ax)
    R = np.stack([ax, ay, n], -1)
    cos = np.abs((n * ray).sum(-1)) / np.linalg.norm(ray, axis=-1)
    half = 0.75 * STRIDE * c[:, 2] / K[0, 0] / np.maximum(cos, 0.3)
    P = len(u)
    return Primitives(
        centers=torch.tensor(c, dtype=torch.float32),
        quats=rotmat_to_quat(torch.tensor(R)).float(),
        radii=torch.tensor(np.stack([half, half], -1), dtype=torch.float32),
        view=torch.full((P,), view),
        cell=torch.zeros(P, 2, dtype=torch.long),
        level=torch.ones(P, dtype=torch.long),
    )


def _view(p: dict, v: int, prims: Primitives) -> RefineView:
    T_cam_from_1 = torch.eye(4) if v == 0 else invert_pose(torch.tensor(p["T_1_from_2"], dtype=torch.float32))
    image = torch.tensor(p["images"][v], dtype=torch.float32).permute(2, 0, 1) / 255
    return RefineView(image, torch.tensor(p["K"][v], dtype=torch.float32), T_cam_from_1, prims)


def _abs_rel(view: RefineView, p: dict, v: int) -> float:
    H, W = p["depth"][v].shape
    pr = view.prims
    r = render_primitives(pr.centers, pr.quats, pr.radii, view.K, view.T_cam_from_1, H, W)
    d = torch.where(r.alpha > 0.5, r.depth / r.alpha.clamp_min(1e-6), torch.zeros_like(r.depth))
    return depth_metrics(d.numpy(), p["depth"][v].astype(np.float32)).abs_rel


def test_refinement_lowers_the_depth_error(synthetic_pairs) -> None:
    p = synthetic_pairs[1]
    rng = np.random.default_rng(0)
    views = []
    for v in range(2):
        true = _primitives(p["depth"][v], p["normal"][v], p["K"][v], v)
        noise = torch.tensor(np.exp(rng.uniform(-0.15, 0.15, len(true))), dtype=torch.float32)
        disturbed = Primitives(**{**true.__dict__, "centers": true.centers * noise[:, None]})
        if v == 1:  # into the scene (camera-1) frame
            disturbed = disturbed.transformed(torch.tensor(p["T_1_from_2"], dtype=torch.float32), new_frame=0)
        views.append(_view(p, v, disturbed))
    before = [_abs_rel(views[v], p, v) for v in range(2)]
    new1, new2, stats = refine_pair(views[0], views[1])
    after = [
        _abs_rel(RefineView(**{**views[v].__dict__, "prims": n}), p, v) for v, n in enumerate((new1, new2))
    ]
    assert stats["steps"] > 0 and stats["loss_last"] < stats["loss_first"]
    assert after[0] < 0.8 * before[0], (before, after)
    assert after[1] < 0.8 * before[1], (before, after)
    # bounded: no centre moved along its ray by more than the documented factor
    ratio = new1.centers.norm(dim=-1) / views[0].prims.centers.norm(dim=-1)
    assert float(ratio.max()) <= np.exp(0.4) + 1e-4 and float(ratio.min()) >= np.exp(-0.4) - 1e-4


def test_refinement_is_deterministic_and_keeps_the_inputs(synthetic_pairs) -> None:
    p = synthetic_pairs[0]
    views = [_view(p, v, _primitives(p["depth"][v], p["normal"][v], p["K"][v], v)) for v in range(2)]
    views[1] = RefineView(**{**views[1].__dict__, "prims": views[1].prims.transformed(
        torch.tensor(p["T_1_from_2"], dtype=torch.float32), new_frame=0)})  # fmt: skip
    c0 = views[0].prims.centers.clone()
    a = refine_pair(*views, steps=3)
    b = refine_pair(*views, steps=3)
    torch.testing.assert_close(a[0].centers, b[0].centers, rtol=0, atol=0)
    torch.testing.assert_close(views[0].prims.centers, c0, rtol=0, atol=0)
    with torch.inference_mode():  # callable from inside inference mode (the evaluation runs so)
        c = refine_pair(*views, steps=3)
    torch.testing.assert_close(a[1].quats, c[1].quats, rtol=0, atol=0)


def test_photometric_error_is_zero_for_identical_images() -> None:
    img = torch.rand(3, 20, 30, generator=torch.Generator().manual_seed(0))
    assert float(photometric_error(img, img).abs().max()) < 1e-6
    assert float(photometric_error(img, 1 - img).mean()) > 0.1
