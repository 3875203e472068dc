"""Quaternion -> rotation matrix: one owner (`plana3r_ext.common.quat_to_rotmat`), equal to the textbook
formula bit for bit, and consistent with the renderer's fused `camera_frames`."""

from __future__ import annotations

import pytest
import torch

from plana3r_core import geometry


def _textbook(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = (q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)).unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def test_geometry_uses_the_kernel_package_owner() -> None:
    from plana3r_ext import common

    assert geometry.quat_to_rotmat is common.quat_to_rotmat


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_equals_the_textbook_formula_bit_for_bit(dtype) -> None:
    g = torch.Generator().manual_seed(11)
    q = torch.randn(7, 5, 4, generator=g, dtype=dtype) * torch.rand(7, 5, 1, generator=g, dtype=dtype) * 3
    q[0, 0] = 0  # zero quaternion -> identity
    q[0, 1] = torch.tensor([1e-14, 0, 0, 0], dtype=dtype)  # below eps
    q[0, 2] = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=dtype)  # half turn about x
    R = geometry.quat_to_rotmat(q)
    assert R.shape == (7, 5, 3, 3)
    assert torch.equal(R, _textbook(q))
    assert torch.equal(R[0, 0], torch.eye(3, dtype=dtype))
    assert torch.equal(R[0, 2], torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=dtype)))
    eye = torch.eye(3, dtype=dtype).expand_as(R[1:])
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(R[1:] @ R[1:].transpose(-1, -2), eye, atol=tol, rtol=0)


def test_single_quaternion_and_gradients() -> None:
    q = torch.tensor([0.9, -0.2, 0.35, 0.1], dtype=torch.float64, requires_grad=True)
    assert geometry.quat_to_rotmat(q).shape == (3, 3)
    assert torch.autograd.gradcheck(geometry.quat_to_rotmat, (q,))


def test_fused_camera_frames_are_the_same_map() -> None:
    from plana3r_ext.common import camera_frames

    g = torch.Generator().manual_seed(2)
    q = torch.randn(50, 4, generator=g, dtype=torch.float64)
    _, frames = camera_frames(torch.zeros(50, 3, dtype=torch.float64), q, torch.eye(4, dtype=torch.float64))
    torch.testing.assert_close(frames.transpose(-1, -2), geometry.quat_to_rotmat(q), atol=1e-14, rtol=0)
