"""The fused camera-frame transform (`plana3r_ext.common.camera_frames`) against the element-wise route it
replaced (quaternion -> matrix entry by entry, then R_cw @ R(q)), and the host-side intrinsics hand-off."""

from __future__ import annotations

import math

import pytest
import torch

from plana3r_core.geometry import make_pose, quat_to_rotmat
from plana3r_core.render import _check_values, render_primitives


def _elementwise(centers, quats, T):
    R = T[:3, :3]
    return centers @ R.T + T[:3, 3], R @ quat_to_rotmat(quats)


def _pose(dtype):
    R = quat_to_rotmat(torch.tensor([0.9, -0.2, 0.35, 0.1], dtype=dtype))
    return make_pose(R, torch.tensor([0.4, -1.2, 2.5], dtype=dtype))


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-14), (torch.float32, 2e-6)])
def test_camera_frames_match_elementwise_route(dtype, tol) -> None:
    from plana3r_ext.common import camera_frames, to_camera_frame

    g = torch.Generator().manual_seed(3)
    c = torch.randn(257, 3, generator=g, dtype=dtype) * 3
    # non-unit quaternions of very different norms; the transform normalises them
    q = torch.randn(257, 4, generator=g, dtype=dtype) * torch.logspace(-3, 3, 257, dtype=dtype)[:, None]
    T = _pose(dtype)
    c_ref, axes_ref = _elementwise(c, q, T)
    c_cam, frames = camera_frames(c, q, T)
    assert frames.is_contiguous() and c_cam.is_contiguous()
    assert frames.shape == (257, 3, 3) and frames.dtype == dtype
    torch.testing.assert_close(c_cam, c_ref, rtol=0, atol=tol * 10)
    torch.testing.assert_close(frames, axes_ref.transpose(-1, -2), rtol=0, atol=tol)
    # rows are orthonormal frames: F F^T = I
    eye = torch.eye(3, dtype=dtype).expand(257, 3, 3)
    torch.testing.assert_close(frames @ frames.transpose(-1, -2), eye, rtol=0, atol=tol * 4)
    c2, axes = to_camera_frame(c, q, T)
    assert torch.equal(c2, c_cam) and torch.equal(axes, frames.transpose(-1, -2))


def test_camera_frames_zero_quaternion_is_identity() -> None:
    from plana3r_ext.common import camera_frames

    dt = torch.float64
    _, frames = camera_frames(torch.zeros(2, 3, dtype=dt), torch.zeros(2, 4, dtype=dt), T := _pose(dt))
    assert torch.equal(frames, T[:3, :3].T.expand(2, 3, 3))


def test_camera_frames_gradients_match_elementwise_route() -> None:
    from plana3r_ext.common import camera_frames

    g = torch.Generator().manual_seed(4)
    dt = torch.float64
    c = torch.randn(9, 3, generator=g, dtype=dt).requires_grad_()
    q = torch.randn(9, 4, generator=g, dtype=dt).requires_grad_()
    T = _pose(dt).requires_grad_()
    up_c, up_f = torch.randn(9, 3, generator=g, dtype=dt), torch.randn(9, 3, 3, generator=g, dtype=dt)
    c_cam, frames = camera_frames(c, q, T)
    new = torch.autograd.grad((c_cam * up_c).sum() + (frames * up_f).sum(), [c, q, T])
    c_ref, axes_ref = _elementwise(c, q, T)
    ref = torch.autograd.grad((c_ref * up_c).sum() + (axes_ref.transpose(-1, -2) * up_f).sum(), [c, q, T])
    for a, b in zip(new, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    assert torch.autograd.gradcheck(lambda c, q: camera_frames(c, q, T.detach()), (c, q))


def test_check_values_returns_intrinsics_and_empty_scene_passes() -> None:
    K = torch.tensor([[410.5, 0.0, 250.25], [0.0, 390.0, 170.75], [0.0, 0.0, 1.0]])
    c, q, r = torch.zeros(0, 3), torch.zeros(0, 4), torch.zeros(0, 2)
    assert _check_values(c, q, r, K, torch.eye(4)) == (410.5, 390.0, 250.25, 170.75)
    # float64 primitives with a float32 K: the host copy promotes, the values are the same
    d = torch.float64
    c, q, r = torch.zeros(1, 3, dtype=d), torch.tensor([[1.0, 0, 0, 0]], dtype=d), torch.ones(1, 2, dtype=d)
    assert _check_values(c, q, r, K, torch.eye(4, dtype=d)) == (410.5, 390.0, 250.25, 170.75)


@pytest.mark.parametrize("bad,match", [(math.inf, "must be finite"), (math.nan, "radii must be >= 0")])
def test_non_finite_radii_are_reported(bad, match) -> None:
    c, q = torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0, 0, 0]])
    K = torch.tensor([[50.0, 0, 20], [0, 50.0, 15], [0, 0, 1]])
    with pytest.raises(ValueError, match=match):
        render_primitives(c, q, torch.tensor([[0.3, bad]]), K, torch.eye(4), 30, 40, backend="reference")


def test_compiled_intrinsics_hand_off_is_exact(compiled: None) -> None:
    """`render_primitives` hands the op the intrinsics it read during its checks; reading them from K
    inside `rasterize` gives the same maps bit for bit."""
    from plana3r_ext.ops import rasterize

    g = torch.Generator().manual_seed(5)
    c = torch.randn(40, 3, generator=g) * torch.tensor([0.6, 0.4, 0.5]) + torch.tensor([0.0, 0.0, 3.0])
    q, r = torch.randn(40, 4, generator=g), torch.rand(40, 2, generator=g) * 0.3 + 0.05
    K = torch.tensor([[80.3, 0.0, 31.7], [0.0, 75.1, 22.2], [0.0, 0.0, 1.0]])
    a = render_primitives(c, q, r, K, torch.eye(4), 48, 64)
    b = rasterize(c, q, r, K, torch.eye(4), 48, 64)
    assert float(a.alpha.sum()) > 10
    for name in ("depth", "alpha", "normal", "median_depth", "prim_id"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_first_call_in_inference_mode_does_not_poison_autograd(monkeypatch) -> None:
    """The cached basis of `camera_frames` must not be an inference tensor even when the very first call
    (e.g. the service's first job) runs under torch.inference_mode: a later training call must backprop."""
    from plana3r_ext import common

    monkeypatch.setattr(common, "_basis_cache", {})
    g = torch.Generator().manual_seed(3)
    c = torch.randn(5, 3, generator=g, dtype=torch.float64)
    q = torch.randn(5, 4, generator=g, dtype=torch.float64)
    T = _pose(torch.float64)
    with torch.inference_mode():
        common.camera_frames(c, q, T)
    assert not any(t.is_inference() for t in common._basis_cache[(torch.float64, c.device)])
    c.requires_grad_(True)
    q.requires_grad_(True)
    c_cam, frames = common.camera_frames(c, q, T)
    (c_cam.sum() + frames.sum()).backward()
    assert q.grad is not None and torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
