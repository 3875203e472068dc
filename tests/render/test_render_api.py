"""The public API's contract: validation errors, features (soft and hard), prim_id, empty scenes."""

from __future__ import annotations

import pytest
import torch
from render_cases import QF, render_c0

from plana3r_core.render import render_primitives


def _args(P: int = 2):
    c = torch.tensor([[0.0, 0.0, 2.0], [0.2, 0.0, 3.0]])[:P]
    q = torch.tensor([QF, QF])[:P]
    r = torch.tensor([[0.3, 0.3], [0.6, 0.6]])[:P]
    K = torch.tensor([[50.0, 0, 20], [0, 50.0, 15], [0, 0, 1]])
    return c, q, r, K, torch.eye(4), 30, 40


@pytest.mark.parametrize(
    "change,err,match",
    [
        (lambda a: (a[0][:, :2], *a[1:]), ValueError, r"centers must have shape \[\*, 3\]"),
        (lambda a: (a[0], a[1][:1], *a[2:]), ValueError, r"quats_wxyz must have shape \[2, 4\]"),
        (lambda a: (a[0], a[1], a[2][:, :1], *a[3:]), ValueError, "radii must have shape"),
        (lambda a: (a[0].double(), *a[1:]), ValueError, "quats_wxyz must match centers"),
        (lambda a: (a[0].long(), *a[1:]), TypeError, "floating-point"),
        (lambda a: (*a[:2], -a[2], *a[3:]), ValueError, "radii must be >= 0"),
        (lambda a: (a[0] * float("nan"), *a[1:]), ValueError, "must be finite"),
        (lambda a: (a[0], a[1] * 0, *a[2:]), ValueError, "non-zero norm"),
        (lambda a: (*a[:3], a[3] * 0, *a[4:]), ValueError, "fx > 0"),
        (
            lambda a: (*a[:3], a[3] + torch.tensor([[0, 0.5, 0], [0, 0, 0], [0, 0, 0]]), *a[4:]),
            ValueError,
            "no skew",
        ),
        (lambda a: (*a[:5], 0, a[6]), ValueError, "height must be a positive int"),
        (lambda a: (*a[:6], 4.5), ValueError, "width must be a positive int"),
    ],
)
def test_bad_input_raises_clear_errors(change, err, match) -> None:
    with pytest.raises(err, match=match):
        render_primitives(*change(_args()), backend="reference")


def test_bad_options() -> None:
    with pytest.raises(ValueError, match="backend must be"):
        render_primitives(*_args(), backend="fast")
    with pytest.raises(ValueError, match="lambda_edge"):
        render_primitives(*_args(), lambda_edge=0.0)
    with pytest.raises(ValueError, match=r"features must have shape \[2, \*\]"):
        render_primitives(*_args(), features=torch.ones(3, 2))


def test_soft_and_hard_features(backend: str) -> None:
    # A (z = 2, r = 0.25) in front of B (z = 3, r = 0.6); at x = 383 on row 240 A's soft edge blends
    # alpha_A = 0.0948517 of A over B (oracle C).
    prims = [((0, 0, 2.0), (0.25, 0.25), QF), ((0, 0, 3.0), (0.6, 0.6), QF)]
    f = torch.tensor([[1.0, 10.0], [2.0, 20.0]])
    soft = render_c0(prims, backend, features=f)
    hard = render_c0(prims, backend, features=f, hard=True)
    a = 0.0948517
    assert soft.features[:, 240, 383].tolist() == pytest.approx(
        [a * 1 + (1 - a) * 2, 10 * a + 20 * (1 - a)], abs=1e-4
    )
    assert hard.features[:, 240, 383].tolist() == [2.0, 20.0]  # the max-weight contributor is B
    assert hard.features[:, 240, 320].tolist() == [1.0, 10.0]
    assert hard.features[:, 0, 0].tolist() == [0.0, 0.0] and int(hard.prim_id[0, 0]) == -1
    # hard changes the features only
    torch.testing.assert_close(soft.depth, hard.depth, rtol=0, atol=0)
    # gradients: hard sends the upstream gradient to the picked primitive's features
    ff = f.clone().requires_grad_()
    o = render_c0(prims, backend, features=ff, hard=True)
    (g,) = torch.autograd.grad(o.features[:, 240, 383].sum(), [ff])
    assert g.tolist() == [[0.0, 0.0], [1.0, 1.0]]


def test_empty_and_invisible_scenes(backend: str) -> None:
    c, q, r, K, T, H, W = _args(0)
    o = render_primitives(c, q, r, K, T, H, W, backend=backend, features=torch.zeros(0, 4))
    assert float(o.alpha.abs().sum()) == 0 and bool((o.prim_id == -1).all()) and o.features.shape == (4, H, W)
    # Everything behind the camera: nothing drawn, and backward still works (zero gradients).
    c, q, r, K, T, H, W = _args()
    cc = (c * torch.tensor([1.0, 1.0, -1.0])).requires_grad_()
    o = render_primitives(cc, q, r, K, T, H, W, backend=backend)
    assert float(o.alpha.detach().sum()) == 0
    (g,) = torch.autograd.grad(o.depth.sum() + o.alpha.sum(), [cc])
    assert float(g.abs().sum()) == 0


def test_opcheck_registration(compiled: None) -> None:
    """torch.library.opcheck: schema, autograd registration and the fake (meta) kernels of the op.

    `test_aot_dispatch_dynamic` is not run: it compares raw outputs of two calls, and the contributor
    buffer's planes beyond n_contrib[pixel] are deliberately left uninitialised (filling 30 x H x W ids
    would cost more than the rest of the forward on a CPU)."""
    from plana3r_ext.common import to_camera_frame

    dt = torch.float64
    c = torch.tensor([[0.0, 0, 2], [0.2, 0.1, 3], [-0.3, 0, 2.5]], dtype=dt)
    q = torch.tensor([[0, 1.0, 0, 0], [0.1, 1, 0.1, 0], [0, 1, 0, 0.2]], dtype=dt)
    r = torch.tensor([[0.3, 0.3], [0.5, 0.4], [0.2, 0.6]], dtype=dt)
    cc, axes = to_camera_frame(c, q, torch.eye(4, dtype=dt))
    frames = axes.transpose(-1, -2).contiguous()
    f = torch.randn(3, 2, dtype=dt)
    leaves = [t.detach().requires_grad_() for t in (cc, frames, r, f)]
    args = (*leaves, 30.0, 30.0, 10.0, 8.0, 16, 20, 50.0, False, True)
    result = torch.library.opcheck(
        torch.ops.plana3r.rasterize_fwd.default,
        args,
        test_utils=("test_schema", "test_autograd_registration", "test_faketensor"),
    )
    assert set(result.values()) == {"SUCCESS"}
    # inference only (need_backward=False): empty contributor buffers, the fake kernel must agree
    plain = (cc, frames, r, torch.zeros(3, 0, dtype=dt), 30.0, 30.0, 10.0, 8.0, 16, 20, 50.0, False, False)
    result = torch.library.opcheck(
        torch.ops.plana3r.rasterize_fwd.default, plain, test_utils=("test_schema", "test_faketensor")
    )
    assert set(result.values()) == {"SUCCESS"}


def test_cpu_output_blocks_are_recycled(compiled: None) -> None:
    """The CPU op keeps freed output blocks for the next call of the same size (no fresh pages, no page
    faults per call); a recycled block is fully overwritten, so a render after a different one is exact."""
    from bench.room_layout import room_scene
    from plana3r_core.render import render_primitives

    a, b = room_scene(90, height=64, width=96, seed=1), room_scene(60, height=64, width=96, seed=2)

    def draw(s):
        with torch.no_grad():
            return render_primitives(s.centers, s.quats, s.radii, s.K, s.T_cam_from_world, s.height, s.width)

    first = draw(b)
    expect = [t.clone() for t in (first.depth, first.alpha, first.normal, first.median_depth, first.prim_id)]
    ptrs = {t.data_ptr() for t in (first.depth, first.alpha, first.normal, first.median_depth, first.prim_id)}
    del first
    other = draw(a)  # reuses b's blocks, writes a
    assert {t.data_ptr() for t in (other.depth, other.normal, other.prim_id)} <= ptrs
    del other
    again = draw(b)  # reuses blocks holding a's maps
    for got, want in zip((again.depth, again.alpha, again.normal, again.median_depth, again.prim_id), expect,
                         strict=True):  # fmt: skip
        assert torch.equal(got, want)
    assert again.depth.is_contiguous() and again.prim_id.dtype == torch.int64
