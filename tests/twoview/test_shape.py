"""Depth shape from the matches (plana3r_core.twoview.shape, pipeline step `_shape`): on a synthetic scene
whose "network" depth is a known compression of the true depth, the triangulated points undo it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from plana3r_core.data import synthetic
from plana3r_core.data.cameras import CameraConfig
from plana3r_core.data.synthetic import HELDOUT_SEED_BASE, SyntheticConfig, generate_pair
from plana3r_core.export.summary import build_summary
from plana3r_core.metrics import depth_metrics
from plana3r_core.model import load_model
from plana3r_core.options import ReconstructOptions
from plana3r_core.pipeline import reconstruct
from plana3r_core.primitives import Primitives
from plana3r_core.render import render_primitives
from plana3r_core.scaling import rotation_angle_deg
from plana3r_core.twoview import shape

W, H, CELL = 128, 96, 16
K = np.array([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])
COMPRESSION = 0.6  # network depth d = 2 (z / 2)^0.6: near too far, far too near (true slope 1 / 0.6)


def _true_depth(col: np.ndarray) -> np.ndarray:
    return 1.0 * 1.3**col  # 1 m .. 6.3 m over the 8 columns of cells


def _network(z: np.ndarray) -> np.ndarray:
    return 2.0 * (z / 2.0) ** COMPRESSION


def _scene() -> tuple[Primitives, np.ndarray]:
    """Camera-facing squares, one per CELL x CELL cell, at the compressed depth; and the true depth map."""
    v, u = np.mgrid[CELL // 2 : H : CELL, CELL // 2 : W : CELL].reshape(2, -1).astype(float)
    col = (u // CELL).astype(int)
    z = _true_depth(col)
    d = _network(z)
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], -1)
    half = 0.55 * CELL * d / K[0, 0]  # a little overlap: no holes between the cells
    P = len(u)
    facing = torch.tensor([[0.0, 1.0, 0, 0]] * P, dtype=torch.float64)  # normal -z: facing the camera
    prims = Primitives(
        centers=torch.tensor(ray * d[:, None]), quats=facing,
        radii=torch.tensor(np.stack([half, half], -1)), view=torch.zeros(P, dtype=torch.long),
        cell=torch.zeros(P, 2, dtype=torch.long), level=torch.ones(P, dtype=torch.long),
    )  # fmt: skip
    gt = _true_depth(np.arange(W)[None, :].repeat(H, 0) // CELL)
    return prims, gt


def _points(columns: tuple[int, ...], per_cell: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Pixels inside the cells of `columns` (every row) with their true depth."""
    rng = np.random.default_rng(seed)
    px, z = [], []
    for c in columns:
        for r in range(H // CELL):
            q = rng.uniform(2, CELL - 2, (per_cell, 2)) + [c * CELL, r * CELL]
            px.append(q)
            z.append(np.full(per_cell, _true_depth(np.array(c))))
    return np.concatenate(px), np.concatenate(z)


def _depth(prims: Primitives) -> np.ndarray:
    r = render_primitives(prims.centers, prims.quats, prims.radii, torch.from_numpy(K), torch.eye(4).double(),
                          H, W)  # fmt: skip
    return torch.where(r.alpha > 0.5, r.depth / r.alpha.clamp_min(1e-6), torch.zeros_like(r.depth)).numpy()


def _abs_rel(prims: Primitives, gt: np.ndarray, columns=None) -> float:
    d = _depth(prims)
    if columns is not None:
        keep = np.isin(np.arange(W)[None, :].repeat(H, 0) // CELL, columns)
        d, gt = np.where(keep, d, 0.0), np.where(keep, gt, np.nan)
    return depth_metrics(d, gt).abs_rel


def test_remap_recovers_a_known_log_slope() -> None:
    rng = np.random.default_rng(1)
    d = rng.uniform(0.8, 4.0, 200)
    z = 1.7 * d**1.5
    fit = shape.fit_remap(d, z)
    assert fit.slope == pytest.approx(1.5, rel=0.03)
    # factor at depth d: z / d
    at = np.array([1.0, 3.0])
    np.testing.assert_allclose(np.exp(fit.log_factor(at)), 1.7 * at**0.5, rtol=0.03)
    z_bad = z.copy()
    z_bad[:40] *= rng.uniform(3, 6, 40)  # 20 % gross outliers (wrong matches)
    assert shape.fit_remap(d, z_bad).slope == pytest.approx(1.5, rel=0.1)


def test_points_without_a_depth_range_give_one_factor() -> None:
    d = np.full(50, 2.0) * np.exp(np.random.default_rng(2).normal(0, 0.01, 50))
    fit = shape.fit_remap(d, 3.0 * d)
    assert fit.slope == pytest.approx(1.0, abs=0.1)  # the prior: nothing says the shape is wrong
    assert fit.summary()["factor_at_points"] == pytest.approx(3.0, rel=0.01)
    assert shape.fit_remap(d[: shape.MIN_POINTS - 1], 3.0 * d[: shape.MIN_POINTS - 1]) is None


def test_correct_view_undoes_a_compressed_depth() -> None:
    prims, gt = _scene()
    with_points = (0, 2, 4, 6)
    px, z = _points(with_points)
    before = _abs_rel(prims, gt)
    out, summ = shape.correct_view(prims, torch.from_numpy(K), (H, W), px, z)
    assert summ["applied"] and summ["slope"] > 1.3 and summ["primitives_with_points"] == 4 * (H // CELL)
    after = _abs_rel(out, gt)
    assert before > 0.2 and after < 0.25 * before
    # the columns without points, inside the points' depth range, are moved by the remap alone
    between = (1, 3, 5)
    assert _abs_rel(out, gt, between) < 0.5 * _abs_rel(prims, gt, between)
    # one factor cannot do it: its best is the median ratio (true over network depth) for every primitive
    ratio = np.median(z / _network(z))
    one = shape.scale_about_camera(prims, torch.full((len(prims.centers),), float(ratio)))
    assert after < 0.5 * _abs_rel(one, gt)


def test_correction_moves_along_rays_keeps_orientation_and_is_scale_equivariant() -> None:
    prims, _ = _scene()
    px, z = _points((0, 3, 6))
    out, _ = shape.correct_view(prims, torch.from_numpy(K), (H, W), px, z)
    torch.testing.assert_close(out.quats, prims.quats)
    f = out.centers.norm(dim=1) / prims.centers.norm(dim=1)
    torch.testing.assert_close(out.centers, prims.centers * f[:, None])  # along the viewing rays
    torch.testing.assert_close(out.radii, prims.radii * f[:, None])  # the same pixels covered
    c = 2.5
    big = Primitives(**{**vars(prims), "centers": prims.centers * c, "radii": prims.radii * c})
    out_big, _ = shape.correct_view(big, torch.from_numpy(K), (H, W), px, z * c)
    torch.testing.assert_close(out_big.centers, out.centers * c, rtol=1e-6, atol=1e-9)


def test_too_few_points_leave_the_view_as_it_is() -> None:
    prims, _ = _scene()
    px, z = _points((2,), per_cell=1)
    px, z = px[:3], z[:3]
    out, summ = shape.correct_view(prims, torch.from_numpy(K), (H, W), px, z)
    assert out is prims and not summ["applied"] and "fewer than" in summ["reason"]


@pytest.fixture(scope="module")
def model():
    return load_model("tiny")


@pytest.fixture(scope="module")
def room() -> dict:
    p = generate_pair(HELDOUT_SEED_BASE + 104, SyntheticConfig(camera=CameraConfig(width=320, height=240)))
    return {
        "images": [(p["rgb"][v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for v in range(2)],
        "K": [p["K"][v].double().numpy() for v in range(2)],
        "depth": [p["depth"][v].numpy().astype(np.float64) for v in range(2)],
        "T_1_from_2": p["T_1_from_2"].double().numpy(),
    }


def test_pipeline_step_with_a_baseline_hint(model, room) -> None:
    b = float(np.linalg.norm(room["T_1_from_2"][:3, 3]))

    def run(mode: str, hint: bool):
        opts = ReconstructOptions(refine=False, depth_shape=mode, scale={"baseline_m": b} if hint else None)
        return reconstruct(room["images"], room["K"], model, opts)

    off, on = run("off", True), run("hint", True)
    s = build_summary(on)
    assert all(v.depth_shape is not None and v.depth_shape.applied for v in s.views)
    assert s.views[0].depth_shape.points >= shape.MIN_POINTS
    assert all(v.depth_shape is None for v in build_summary(off).views)
    np.testing.assert_allclose(on.views[1].T_1_from_k, off.views[1].T_1_from_k)  # the pose is not touched
    assert not np.allclose(on.views[0].depth, off.views[0].depth)
    # the matches are true to the room: view 1's depth error does not grow (it drops on this room)
    err = [depth_metrics(r.views[0].depth, room["depth"][0]).abs_rel for r in (off, on)]
    assert err[1] <= err[0]
    plain = build_summary(run("hint", False))  # no hint: "hint" leaves the network's depth, and says why
    assert not plain.views[0].depth_shape.applied and "no scale hint" in plain.views[0].depth_shape.reason


@pytest.fixture(scope="module")
def room3() -> dict:
    """The room of `room` with a third photo at a pose of its own: half-way between cameras 1 and 2, turned
    as camera 2 (rendered by the generator from the same scene)."""
    seen = {}
    real = synthetic.render_view

    def keep(scene, *a, **kw):
        seen.setdefault("scene", scene)
        return real(scene, *a, **kw)

    synthetic.render_view = keep
    try:
        p = generate_pair(
            HELDOUT_SEED_BASE + 104, SyntheticConfig(camera=CameraConfig(width=320, height=240))
        )
    finally:
        synthetic.render_view = real
    Tw = [p["T_world_from_cam"][v].double().numpy() for v in range(2)]
    T3 = Tw[1].copy()
    T3[:3, 3] = (Tw[0][:3, 3] + Tw[1][:3, 3]) / 2
    K = [p["K"][v].double().numpy() for v in range(2)]
    v3 = synthetic.render_view(seen["scene"], K[1], T3, 240, 320, np.random.default_rng(3))
    rgb = [p["rgb"][0], p["rgb"][1], v3["rgb"]]
    return {
        "images": [(im.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for im in rgb],
        "K": [K[0], K[1], K[1]],
        "depth": [p["depth"][0].numpy(), p["depth"][1].numpy(), v3["depth"].numpy()],
        "T_world_from_cam": [Tw[0], Tw[1], T3],
    }


def test_pipeline_step_with_three_views_and_device_poses(model, room3) -> None:
    """N = 3 photos at three distinct true poses: every view (1, 2 and 3) is corrected by the pair that
    brought it in (the points triangulated again through the device's poses), and each view's depth error
    against the room drops to below 0.95 x the uncorrected one."""
    Tw = room3["T_world_from_cam"]
    assert (
        rotation_angle_deg(Tw[2][:3, :3].T @ Tw[0][:3, :3]) > 1
        and np.linalg.norm(Tw[2][:3, 3] - Tw[0][:3, 3]) > 0.1
    )
    hint = {"poses": [T.tolist() for T in Tw]}
    runs = {m: reconstruct(room3["images"], room3["K"], model, ReconstructOptions(refine=False,
            depth_shape=m, scale=hint)) for m in ("off", "hint")}  # fmt: skip
    s = build_summary(runs["hint"])
    assert [v.depth_shape.applied for v in s.views] == [True, True, True]
    for k in range(3):
        err = [depth_metrics(runs[m].views[k].depth, room3["depth"][k]).abs_rel for m in ("off", "hint")]
        assert err[1] < 0.95 * err[0], (k, err)


def test_nearest_pixel_sampler_rounds_and_fills_outside() -> None:
    from plana3r_core.twoview.scale import DepthMap, sample_nearest

    image = np.arange(12, dtype=np.int64).reshape(3, 4)  # value = 4 v + u
    px = np.array([[0.4, 0.4], [2.6, 1.2], [3.4, 2.4], [3.6, 0.0], [-0.6, 1.0], [1.0, 2.6]])
    np.testing.assert_array_equal(sample_nearest(image, px, fill=-1), [0, 7, 11, -1, -1, -1])
    # a depth map through its affine (uploaded pixels at twice the map's size): the same pixels
    half = np.diag([0.5, 0.5, 1.0])
    np.testing.assert_array_equal(DepthMap(image.astype(float), half).sample(2 * px), [0, 7, 11, 0, 0, 0])
