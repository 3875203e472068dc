"""float64 `torch.autograd.gradcheck` on tiny scenes: the gradients are exact derivatives of what is
rendered (soft edges, occlusion blend, median, soft features; the camera pose too, through torch).

The scene keeps every pixel away from the discrete events (alpha at the 1e-4 cut, an edge exactly on a
pixel centre, T at 0.5 or 1e-4) by more than gradcheck's eps = 1e-6; the fixed seed was checked once.
"""

from __future__ import annotations

import pytest
import torch

from plana3r_core.render import render_primitives


def _inputs() -> tuple[torch.Tensor, ...]:
    dt = torch.float64
    centers = torch.tensor([[0.02, 0.01, 2.0], [0.25, -0.1, 2.6], [-0.2, 0.15, 3.1]], dtype=dt)
    quats = torch.tensor([[0.05, 1.0, 0.1, 0.02], [0.1, 0.95, -0.1, 0.2], [-0.05, 1.0, 0.05, -0.3]], dtype=dt)
    radii = torch.tensor([[0.31, 0.27], [0.33, 0.24], [0.45, 0.38]], dtype=dt)
    feats = torch.tensor([[1.0, -0.5], [0.3, 2.0], [-1.2, 0.7]], dtype=dt)
    return centers, quats, radii, feats


K = torch.tensor([[23.0, 0, 8.3], [0, 21.0, 6.1], [0, 0, 1]], dtype=torch.float64)
H, W = 13, 17


@pytest.mark.parametrize("hard", [False, True])
def test_gradcheck(backend: str, hard: bool) -> None:
    if backend == "compiled":
        from plana3r_ext.loader import load

        load()
    g = torch.Generator().manual_seed(0)
    up = [
        torch.randn(s, generator=g, dtype=torch.float64)
        for s in ((H, W), (H, W), (3, H, W), (H, W), (2, H, W))
    ]
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, 3] = torch.tensor([0.01, -0.02, 0.03], dtype=torch.float64)
    rot_xyz = torch.tensor([0.02, -0.01, 0.015], dtype=torch.float64, requires_grad=True)

    def f(centers, quats, radii, feats, rot):
        # a differentiable small rotation of the camera (first-order exponential map, then SVD-free fix-up)
        Kx = torch.zeros(3, 3, dtype=rot.dtype)
        Kx[0, 1], Kx[0, 2], Kx[1, 2] = -rot[2], rot[1], -rot[0]
        Kx = Kx - Kx.T
        T = pose.clone()
        T[:3, :3] = torch.linalg.matrix_exp(Kx)
        o = render_primitives(centers, quats, radii, K, T, H, W, lambda_edge=30.0, features=feats, hard=hard,
                              backend=backend)  # fmt: skip
        maps = (o.depth, o.alpha, o.normal, o.median_depth, o.features)
        return sum((m * u).sum() for m, u in zip(maps, up, strict=True))

    inputs = tuple(t.clone().requires_grad_() for t in _inputs()) + (rot_xyz,)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)
