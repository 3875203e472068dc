"""Shared setup of the renderer tests: the oracle camera C0 and quaternion helpers (oracle §9)."""

from __future__ import annotations

import math

import torch

from plana3r_core.render import RenderOutput, render_primitives

W0, H0 = 640, 480
K0 = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]
QF = [0.0, 1.0, 0.0, 0.0]  # 180 deg about x: a_x = (1,0,0), a_y = (0,-1,0), n = (0,0,-1) faces the camera


def qmul(a: list[float], b: list[float]) -> list[float]:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]


def qy(t: float) -> list[float]:
    return [math.cos(t / 2), 0.0, math.sin(t / 2), 0.0]


def qz(t: float) -> list[float]:
    return [math.cos(t / 2), 0.0, 0.0, math.sin(t / 2)]


def render_c0(prims, backend: str, lam: float = 1500.0, dtype=torch.float32, **kw) -> RenderOutput:
    """Render [(centre, (rx, ry), quat), ...] with camera C0 (identity pose)."""
    c = torch.tensor([p[0] for p in prims], dtype=dtype)
    r = torch.tensor([p[1] for p in prims], dtype=dtype)
    q = torch.tensor([p[2] for p in prims], dtype=dtype)
    K = torch.tensor(K0, dtype=dtype)
    return render_primitives(
        c, q, r, K, torch.eye(4, dtype=dtype), H0, W0, lambda_edge=lam, backend=backend, **kw
    )
