"""Convention pins: asymmetric K (fx != fy, principal point off-centre), H != W, integer pixel centres,
OpenCV axes (x right, y down), and the pose direction (T_cam_from_world maps world into camera).

Expected literals are computed by hand from x = fx X/Z + cx, y = fy Y/Z + cy (written next to each).
"""

from __future__ import annotations

import pytest
import torch
from render_cases import QF

from plana3r_core.geometry import make_pose, quat_to_rotmat
from plana3r_core.render import render_primitives

K = torch.tensor([[400.0, 0.0, 150.3], [0.0, 300.0, 80.6], [0.0, 0.0, 1.0]])
H, W = 170, 260


def _square(center, r=0.1, **kw):
    c = torch.tensor([center])
    return render_primitives(c, torch.tensor([QF]), torch.tensor([[r, r]]), K, torch.eye(4), H, W, **kw)


def test_output_shapes_and_types(backend: str) -> None:
    o = _square((0.0, 0.0, 2.0), backend=backend, features=torch.tensor([[1.0, 2.0, 3.0]]))
    assert o.depth.shape == o.alpha.shape == o.median_depth.shape == o.prim_id.shape == (H, W)
    assert o.normal.shape == (3, H, W) and o.features.shape == (3, H, W)
    assert o.prim_id.dtype == torch.int64 and o.depth.dtype == torch.float32


def test_asymmetric_intrinsics_footprint(backend: str) -> None:
    # Square of half-size 0.1 m at (0.3, -0.2, 2.5): centre pixel (400*0.12 + 150.3, 300*(-0.08) + 80.6)
    # = (198.3, 56.6); half-size 400*0.04 = 16 px in x and 300*0.04 = 12 px in y.
    # Opaque pixels: integer x with |x - 198.3| <= 16 -> 183..214; |y - 56.6| <= 12 -> 45..68.
    o = _square((0.3, -0.2, 2.5), backend=backend)
    ys, xs = torch.nonzero(o.alpha == 1.0, as_tuple=True)
    assert (int(xs.min()), int(xs.max()), int(ys.min()), int(ys.max())) == (183, 214, 45, 68)
    assert float(o.depth[56, 198]) == pytest.approx(2.5, rel=1e-6)


def test_image_axes_x_right_y_down(backend: str) -> None:
    # +X appears to the right of the principal point, +Y below it.
    right = _square((0.4, 0.0, 2.0), backend=backend)
    down = _square((0.0, 0.3, 2.0), backend=backend)
    assert int(right.alpha[80, 230]) == 1 and float(right.alpha[80, 70]) == 0.0  # x = 400*0.2 + 150.3 = 230.3
    assert int(down.alpha[125, 150]) == 1 and float(down.alpha[35, 150]) == 0.0  # y = 300*0.15 + 80.6 = 125.6


def test_pose_direction(backend: str) -> None:
    # Moving the camera +0.2 m along its x axis (world = camera-1 frame) shifts the image of a point
    # at depth 2 by -400*0.2/2 = -40 px: T_cam_from_world has translation -0.2 in x.
    c = torch.tensor([[0.0, 0.0, 2.0]])
    T = make_pose(torch.eye(3), torch.tensor([-0.2, 0.0, 0.0]))
    o = render_primitives(c, torch.tensor([QF]), torch.tensor([[0.02, 0.02]]), K, T, H, W, backend=backend)
    ys, xs = torch.nonzero(o.alpha == 1.0, as_tuple=True)
    assert float(xs.double().mean()) == pytest.approx(150.3 - 40.0, abs=0.6)
    # A rotated camera: rendering the rotated world equals rendering with the inverse pose (float64, so
    # that the two roundings of the transform do not show in the steep lambda = 1500 edge band).
    dt = torch.float64
    c, Kd = c.to(dt), K.to(dt)
    R = quat_to_rotmat(torch.tensor([0.98, 0.05, -0.1, 0.03], dtype=dt))
    T2 = make_pose(R, torch.tensor([0.1, 0.0, -0.2], dtype=dt))
    q = torch.tensor([[0.1, 0.97, 0.05, -0.2]], dtype=dt)
    r = torch.tensor([[0.3, 0.2]], dtype=dt)
    a = render_primitives(c, q, r, Kd, T2, H, W, backend=backend)
    from plana3r_core.geometry import quat_mul, rotmat_to_quat

    c_cam = c @ R.T + T2[:3, 3]
    q_cam = quat_mul(rotmat_to_quat(R)[None], q)
    b = render_primitives(c_cam, q_cam, r, Kd, torch.eye(4, dtype=dt), H, W, backend=backend)
    torch.testing.assert_close(a.depth, b.depth, atol=1e-8, rtol=1e-8)
    assert bool((a.prim_id == b.prim_id).all()) and int((a.prim_id == 0).sum()) > 1000
