"""Oracle cases of planar_rasterizer.md §9 (numbers from planar_rasterizer_oracle.py), for both backends.

Forward cases run in float64 (tolerances = the oracle's printed digits) and in float32 (the production
dtype).  float32 tolerances: 1e-5 relative in opaque interiors; 1e-3 absolute in soft edge bands (at
lambda = 1500 alpha changes by lambda/2 = 750 per metre of offset, and float32 offsets are good to ~1e-7 m
times the rotation/perspective arithmetic); image sums to 0.1 (hundreds of band pixels, each ~1e-4).
Gradient cases (G) run in float64 and must reproduce the oracle's finite differences to their digits.

D and E are the two documented deviations from the published kernel (docs/renderer.md): correct per-pixel
occlusion instead of the `z < z_prev` skip, and whole rectangles instead of the corner-clipping tile box.
"""

from __future__ import annotations

import math

import pytest
import torch
from render_cases import QF, qmul, qy, qz, render_c0

TOLS = {  # dtype -> (image sums, soft-band values, interior relative); reasons in the module docstring
    torch.float64: {"sum": 0.006, "band": 2e-6, "interior": 1e-6},
    torch.float32: {"sum": 0.1, "band": 1e-3, "interior": 1e-5},
}


@pytest.fixture(params=[torch.float64, torch.float32], ids=["f64", "f32"])
def prec(request: pytest.FixtureRequest) -> tuple[torch.dtype, dict[str, float]]:
    return request.param, TOLS[request.param]


def _row(t: torch.Tensor, y: int, xs: tuple[int, ...]) -> list[float]:
    return [float(t[y, x]) for x in xs]


def test_a_fronto_parallel_square(backend: str, prec) -> None:
    dtype, tol = prec
    o = render_c0([((0, 0, 2.0), (0.5, 0.5), QF)], backend, dtype=dtype)
    inside = o.alpha == 1.0
    assert int(inside.sum()) == 63001  # 251 x 251 pixels, |x-320| <= 125 and |y-240| <= 125
    ys, xs = torch.nonzero(inside, as_tuple=True)
    assert (int(xs.min()), int(xs.max()), int(ys.min()), int(ys.max())) == (195, 445, 115, 365)
    torch.testing.assert_close(
        o.depth[inside], torch.full_like(o.depth[inside], 2.0), rtol=tol["interior"], atol=0
    )
    torch.testing.assert_close(
        o.median_depth[inside], torch.full_like(o.depth[inside], 2.0), rtol=1e-6, atol=0
    )
    n = o.normal[:, inside]
    assert torch.allclose(n, torch.tensor([0.0, 0.0, -1.0], dtype=dtype)[:, None].expand_as(n), atol=1e-6)
    assert bool((o.prim_id[inside] == 0).all())
    # (446, 240): u = 0.504, w_x = -6, alpha = 2 sigmoid(-6); the median is still 2 (T = 1 > 0.5 before it).
    assert float(o.alpha[240, 446]) == pytest.approx(0.0049452, abs=tol["band"] / 10)
    assert float(o.depth[240, 446]) == pytest.approx(0.0098905, abs=tol["band"] / 10)
    assert float(o.normal[2, 240, 446]) == pytest.approx(-0.0049452, abs=tol["band"] / 10)
    assert float(o.median_depth[240, 446]) == pytest.approx(2.0, rel=1e-6)
    # (447, 240): alpha would be 2 sigmoid(-12) = 1.2e-5 < 1e-4: every channel is 0, median included.
    assert float(o.alpha[240, 447]) == 0.0 and float(o.depth[240, 447]) == 0.0
    assert float(o.median_depth[240, 447]) == 0.0 and int(o.prim_id[240, 447]) == -1
    assert float(o.alpha.double().sum()) == pytest.approx(63005.985, abs=tol["sum"])


def test_a_back_facing_draws_nothing(backend: str) -> None:
    # normal (0,0,+1), facing away
    o = render_c0([((0, 0, 2.0), (0.5, 0.5), [1.0, 0.0, 0.0, 0.0])], backend)
    for t in (o.depth, o.alpha, o.normal, o.median_depth):
        assert float(t.abs().max()) == 0.0
    assert bool((o.prim_id == -1).all())


def test_a_prime_soft_edges_lambda_36_8(backend: str, prec) -> None:
    dtype, tol = prec
    o = render_c0([((0, 0, 2.0), (0.5, 0.5), QF)], backend, lam=36.8, dtype=dtype)
    expected = [0.926533, 0.853854, 0.647759, 0.198069, 0.042613]
    assert _row(o.alpha, 240, (446, 447, 450, 460, 471)) == pytest.approx(expected, abs=tol["band"])
    assert float(o.depth[240, 446]) == pytest.approx(1.853065, abs=2 * tol["band"])  # D = 2 alpha
    # Deviation (whole rectangles): the published kernel's tile box truncates x = 472 to 0; we draw the
    # untruncated value, and the image sum is the oracle's "without truncation" number.
    assert float(o.alpha[240, 472]) == pytest.approx(0.036888, abs=tol["band"])
    assert float(o.alpha.double().sum()) == pytest.approx(72530.51, abs=tol["sum"])


def test_b_tilted_30_degrees(backend: str, prec) -> None:
    dtype, tol = prec
    q = qmul(qy(math.radians(30)), QF)
    o = render_c0([((0, 0, 2.0), (0.5, 0.5), q)], backend, dtype=dtype)
    # z(x) = 2 / (1 + tan30 (x - 320) / 500)
    assert _row(o.depth, 240, (320, 420, 230)) == pytest.approx(
        [2.0, 1.792966, 2.231951], rel=tol["interior"]
    )
    inside = o.alpha == 1.0
    n = o.normal[:, inside]
    assert torch.allclose(
        n, torch.tensor([-0.5, 0.0, -0.866025], dtype=dtype)[:, None].expand_as(n), atol=1e-6
    )
    row = torch.nonzero(inside[240]).flatten()
    assert (int(row.min()), int(row.max())) == (224, 443)  # opaque range, asymmetric by perspective
    assert float(o.alpha.double().sum()) == pytest.approx(56066.45, abs=tol["sum"])


def test_c_occlusion_and_soft_edge_blend(backend: str, prec) -> None:
    dtype, tol = prec
    o = render_c0([((0, 0, 2.0), (0.25, 0.25), QF), ((0, 0, 3.0), (0.6, 0.6), QF)], backend, dtype=dtype)
    xs = (320, 382, 383, 384, 410)
    assert _row(o.depth, 240, xs) == pytest.approx([2.0, 2.0, 2.905148, 2.999753, 3.0], abs=tol["band"])
    assert _row(o.alpha, 240, xs) == pytest.approx([1.0] * 5, abs=1e-6)
    assert _row(o.median_depth, 240, xs) == pytest.approx([2.0, 2.0, 3.0, 3.0, 3.0], rel=1e-6)
    assert float(o.normal[2, 240, 383]) == pytest.approx(-1.0, abs=1e-6)
    # prim_id is the max-weight contributor: at 383, A has w = 0.095 and B w = 0.905.
    assert [int(o.prim_id[240, x]) for x in xs] == [0, 0, 1, 1, 1]


def test_d_deviation_correct_occlusion(backend: str, prec) -> None:
    dtype, tol = prec
    """Oracle D: the published kernel shows B (2.001027) at x = 327 because of its z_prev skip; A at 2.0
    is nearer there, and a correct renderer shows A."""
    qb = qmul(qy(math.atan(-0.5)), QF)
    o = render_c0([((0, 0, 2.0), (0.5, 0.5), QF), ((0, 0, 1.98702), (0.5, 0.5), qb)], backend, dtype=dtype)
    assert _row(o.depth, 240, (326, 327, 328, 332)) == pytest.approx(
        [1.999014, 2.0, 2.0, 2.0], rel=tol["interior"]
    )
    assert [int(o.prim_id[240, x]) for x in (326, 327, 328)] == [1, 0, 0]


def test_e_deviation_whole_rotated_rectangle(backend: str, prec) -> None:
    dtype, tol = prec
    """Oracle E: the published kernel's box clips the corners of a 45-degree square (x = 472..496 on row
    240 are 0); we draw them (1), x = 497 is the soft edge 0.5588, and the sum is the unclipped one."""
    o = render_c0([((0, 0, 2.0), (0.5, 0.5), qmul(QF, qz(math.radians(45))))], backend, dtype=dtype)
    assert _row(o.alpha, 240, tuple(range(472, 497))) == [1.0] * 25
    assert float(o.alpha[240, 497]) == pytest.approx(0.5588, abs=1e-4)
    assert float(o.alpha.double().sum()) == pytest.approx(62708.65, abs=tol["sum"])


def test_f_invariants(backend: str) -> None:
    # Three stacked opaque squares at z = 2, 3, 4: depth 2, exactly one contributor (the nearest).
    prims = [((0, 0, z), (0.5, 0.5), QF) for z in (4.0, 2.0, 3.0)]
    o = render_c0(prims, backend, lam=60.0)
    assert float(o.depth[240, 320]) == pytest.approx(2.0, rel=1e-6)
    assert int(o.prim_id[240, 320]) == 1
    assert float(o.alpha.min()) >= 0.0 and float(o.alpha.max()) <= 1.0
    soft = (o.alpha > 1e-3) & (o.alpha < 0.999) & (o.median_depth == 2.0)
    assert int(soft.sum()) > 100
    # Depth is not divided by alpha (a lone soft edge of the z = 2 square shows 2 alpha) ...
    lone = soft & (o.depth < 2.0 * o.alpha + 1e-4) & (o.depth > 2.0 * o.alpha - 1e-4)
    assert int(lone.sum()) > 0
    # ... and the normal is not renormalised: |N| = alpha there.
    assert torch.allclose(o.normal[:, lone].norm(dim=0), o.alpha[lone], atol=1e-5)


def test_f_at_most_30_contributors(backend: str) -> None:
    """40 stacked squares seen through their soft edge (alpha ~ 0.05 each): compositing stops at 30.

    Rendered through a 16 x 8 window of C0 around pixel (460, 240) (principal point shifted), to keep the
    reference fast; window pixel (8, 4) is C0 pixel (460, 240)."""
    from plana3r_core.render import render_primitives

    lam, x = 40.0, 460  # at z = 2 + 0.01 k the pixel is just outside every square
    dt = torch.float64
    c = torch.tensor([[0.0, 0.0, 2.0 + 0.01 * k] for k in range(40)], dtype=dt)
    q = torch.tensor([QF] * 40, dtype=dt)
    r = torch.full((40, 2), 0.5, dtype=dt)
    K = torch.tensor([[500.0, 0, 320.0 - 452], [0, 500.0, 240.0 - 236], [0, 0, 1]], dtype=dt)
    o = render_primitives(c, q, r, K, torch.eye(4, dtype=dt), 8, 16, lambda_edge=lam, backend=backend)
    alphas = []
    for k in range(40):
        z = 2.0 + 0.01 * k
        u = (x - 320) / 500 * z
        alphas.append(2.0 / (1.0 + math.exp(lam * (u - 0.5))))
    T, depth = 1.0, 0.0
    for k in range(30):  # the first 30 by depth
        depth += alphas[k] * T * (2.0 + 0.01 * k)
        T *= 1 - alphas[k]
    assert T > 0.1  # the cap, not the transmittance floor, ends compositing here
    assert float(o.alpha[4, 8]) == pytest.approx(1 - T, rel=1e-9)
    assert float(o.depth[4, 8]) == pytest.approx(depth, rel=1e-9)


def _g_inputs(dtype=torch.float64):
    c = torch.tensor([[0.0, 0.0, 2.0]], dtype=dtype, requires_grad=True)
    r = torch.tensor([[0.5011, 0.4013]], dtype=dtype, requires_grad=True)
    q = torch.tensor([QF], dtype=dtype, requires_grad=True)
    return c, q, r


def test_g_sums_and_radius_gradients(backend: str) -> None:
    c, q, r = _g_inputs()
    o = render_c0_tensors(c, q, r, backend)
    assert int((o.alpha == 1).sum()) == 50451  # 251 x 201
    assert float(o.alpha.double().sum()) == pytest.approx(50478.5393, abs=1e-3)
    assert float(o.depth.sum()) == pytest.approx(100957.0786, abs=1e-3)
    (g_r,) = torch.autograd.grad(o.alpha.sum(), [r])
    # Symmetric radii: d/dr_x = d/dr_x+ + d/dr_x- = 2 * 7661.209 (the oracle's FD 15322.42); same for y.
    assert g_r[0].tolist() == pytest.approx([15322.418, 25347.186], abs=2e-3)


def test_g_centre_gradient_is_exact_autograd(backend: str) -> None:
    """We differentiate what we render (docs/renderer.md): dSum(depth)/dc_z is the exact-geometry finite
    difference 32515.78, not the published kernel's convention (50478.54 = Sum alpha)."""
    c, q, r = _g_inputs()
    o = render_c0_tensors(c, q, r, backend)
    g_c, g_q = torch.autograd.grad(o.depth.sum(), [c, q])
    assert float(g_c[0, 2]) == pytest.approx(32515.78, abs=1e-2)
    assert float(g_c[0, :2].abs().max()) < 1e-6  # in-plane terms cancel by symmetry
    assert float(g_q.abs().max()) < 1e-6  # zero by symmetry


@pytest.mark.parametrize("key,expected", [("depth", -3879.89), ("alpha", -194.69)])
def test_g_tilt_gradient(backend: str, key: str, expected: float) -> None:
    theta = torch.tensor(math.radians(30), dtype=torch.float64, requires_grad=True)
    # q_y(theta) (x) q_f = (0, cos(theta/2), 0, -sin(theta/2))
    q = torch.stack([0 * theta, torch.cos(theta / 2), 0 * theta, -torch.sin(theta / 2)])[None]
    c, _, r = _g_inputs()
    o = render_c0_tensors(c.detach(), q, r.detach(), backend)
    (g,) = torch.autograd.grad(getattr(o, key).sum(), [theta])
    assert float(g) == pytest.approx(expected, abs=1e-2)


def render_c0_tensors(c: torch.Tensor, q: torch.Tensor, r: torch.Tensor, backend: str):
    from render_cases import H0, K0, W0

    from plana3r_core.render import render_primitives

    K = torch.tensor(K0, dtype=c.dtype)
    return render_primitives(c, q, r, K, torch.eye(4, dtype=c.dtype), H0, W0, backend=backend)
