"""The compiled CPU op against the torch reference: random scenes, forward and backward, random upstream
gradients on every output (pytorch3d-style `loss = sum(out_i * g_i)`).

float64 comparisons are tight (1e-9 relative): both sides evaluate the same formulas, so only summation
order differs.  float32 comparisons allow rare decision flips (a pixel whose alpha sits at the 1e-4 cut or
two hits at the same depth) on at most 0.1 % of the pixels, and compare gradients by relative L2 error.
"""

from __future__ import annotations

import pytest
import torch

from bench.room_layout import room_scene
from plana3r_core.geometry import quat_normalize
from plana3r_core.render import render_primitives


def confetti(P: int, seed: int, dtype=torch.float64) -> dict:
    """Overlapping, tilted, soft primitives: many contributors per pixel, all code paths."""
    g = torch.Generator().manual_seed(seed)
    centers = torch.cat(
        [torch.rand(P, 2, generator=g) * 2.4 - 1.2, 1.5 + 2.5 * torch.rand(P, 1, generator=g)], 1
    )
    base = torch.tensor([0.0, 1.0, 0.0, 0.0])  # faces the camera
    quats = quat_normalize(base + 0.35 * torch.randn(P, 4, generator=g))
    radii = 0.05 + 0.3 * torch.rand(P, 2, generator=g)
    K = torch.tensor([[70.0, 0, 31.3], [0, 64.0, 20.7], [0, 0, 1]])
    T = torch.eye(4)
    T[:3, 3] = torch.tensor([0.05, -0.02, 0.1])
    feats = torch.randn(P, 3, generator=g)
    t = {"centers": centers, "quats": quats, "radii": radii, "K": K, "T": T, "features": feats}
    return {k: v.to(dtype) for k, v in t.items()} | {"H": 44, "W": 60}


def room(P: int, seed: int, dtype=torch.float64) -> dict:
    s = room_scene(P, height=96, width=128, seed=seed)
    feats = torch.randn(P, 2, generator=torch.Generator().manual_seed(seed))
    t = {
        "centers": s.centers,
        "quats": s.quats,
        "radii": s.radii,
        "K": s.K,
        "T": s.T_cam_from_world,
        "features": feats,
    }
    return {k: v.to(dtype) for k, v in t.items()} | {"H": s.height, "W": s.width}


def run(scene: dict, backend: str, lam: float, hard: bool, upstream: list[torch.Tensor] | None):
    leaves = {k: scene[k].clone().requires_grad_() for k in ("centers", "quats", "radii", "features")}
    o = render_primitives(
        leaves["centers"], leaves["quats"], leaves["radii"], scene["K"], scene["T"], scene["H"], scene["W"],
        lambda_edge=lam, features=leaves["features"], hard=hard, backend=backend,
    )  # fmt: skip
    maps = [o.depth, o.alpha, o.normal, o.median_depth, o.features]
    grads = None
    if upstream is not None:
        loss = sum((m * g).sum() for m, g in zip(maps, upstream, strict=True))
        grads = torch.autograd.grad(loss, list(leaves.values()), allow_unused=True)
    return o, grads


def upstream_for(o, seed: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [
        torch.randn(m.shape, generator=g, dtype=m.dtype)
        for m in (o.depth, o.alpha, o.normal, o.median_depth, o.features)
    ]


CASES = [
    ("confetti", 40, 0, 60.0, False),
    ("confetti", 40, 1, 300.0, True),
    ("confetti", 25, 2, 1500.0, False),
    ("room", 150, 3, 1500.0, True),
    ("room", 190, 4, 200.0, False),
]


@pytest.mark.parametrize("kind,P,seed,lam,hard", CASES)
def test_compiled_matches_reference_float64(
    compiled: None, kind: str, P: int, seed: int, lam: float, hard: bool
) -> None:
    scene = (confetti if kind == "confetti" else room)(P, seed)
    o_ref, _ = run(scene, "reference", lam, hard, None)
    up = upstream_for(o_ref, seed + 100)
    o_ref, g_ref = run(scene, "reference", lam, hard, up)
    o_cmp, g_cmp = run(scene, "compiled", lam, hard, up)
    assert bool((o_ref.prim_id == o_cmp.prim_id).all())
    assert int((o_ref.prim_id >= 0).sum()) > 0.3 * scene["H"] * scene["W"]  # the scene covers the view
    for name in ("depth", "alpha", "normal", "median_depth", "features"):
        torch.testing.assert_close(getattr(o_cmp, name), getattr(o_ref, name), rtol=1e-9, atol=1e-9, msg=name)
    for name, a, b in zip(("centers", "quats", "radii", "features"), g_cmp, g_ref, strict=True):
        assert float(b.abs().max()) > 0, name
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-8 * float(b.abs().max()), msg=name)


@pytest.mark.parametrize("kind,P,seed,lam,hard", CASES[::2])
def test_compiled_matches_reference_float32(
    compiled: None, kind: str, P: int, seed: int, lam: float, hard: bool
) -> None:
    scene = (confetti if kind == "confetti" else room)(P, seed, dtype=torch.float32)
    o_ref, _ = run(scene, "reference", lam, hard, None)
    up = upstream_for(o_ref, seed + 100)
    o_ref, g_ref = run(scene, "reference", lam, hard, up)
    o_cmp, g_cmp = run(scene, "compiled", lam, hard, up)
    same = o_ref.prim_id == o_cmp.prim_id
    assert float(same.float().mean()) >= 0.999
    for name in ("depth", "alpha", "median_depth"):
        diff = (getattr(o_cmp, name) - getattr(o_ref, name)).abs()[same]
        assert float(diff.max()) < 1e-4, name
    for name, a, b in zip(("centers", "quats", "radii", "features"), g_cmp, g_ref, strict=True):
        rel = float((a - b).norm() / b.norm())
        assert rel < 2e-3, (name, rel)


def test_many_soft_contributors_hit_the_cap(compiled: None) -> None:
    """45 tilted soft primitives around the view axis, interleaved in depth: every pixel sees more than 30
    hits (alpha ~ 0.1 each), in an order that differs from the tiles' depth keys, so nearer hits arrive
    after the list is full.  The compiled op must keep exactly the 30 nearest, like the reference."""
    g = torch.Generator().manual_seed(7)
    n = 45
    theta = torch.rand(n, generator=g, dtype=torch.float64) * 6.2832
    z = 2.0 + 0.5 * torch.rand(n, generator=g, dtype=torch.float64)
    centers = torch.stack([0.45 * torch.cos(theta), 0.45 * torch.sin(theta), z], dim=1)
    tilt = 0.05 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    quats = quat_normalize(
        torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64) + torch.cat([tilt, 0 * tilt[:, :1]], 1)
    )
    radii = torch.full((n, 2), 0.25, dtype=torch.float64)
    K = torch.tensor([[400.0, 0, 7.5], [0, 400.0, 7.5], [0, 0, 1]], dtype=torch.float64)
    feats = torch.randn(n, 2, generator=g, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    scene = {
        "centers": centers,
        "quats": quats,
        "radii": radii,
        "K": K,
        "T": T,
        "features": feats,
        "H": 16,
        "W": 16,
    }
    o_ref, _ = run(scene, "reference", 15.0, False, None)
    up = upstream_for(o_ref, 3)
    o_ref, g_ref = run(scene, "reference", 15.0, False, up)
    o_cmp, g_cmp = run(scene, "compiled", 15.0, False, up)
    from plana3r_ext.common import intrinsics_tuple, to_camera_frame

    c, axes = to_camera_frame(centers, quats, scene["T"])
    out = torch.ops.plana3r.rasterize_fwd(c, axes.transpose(-1, -2).contiguous(), radii, feats,
                                          *intrinsics_tuple(K), 16, 16, 15.0, False, True)  # fmt: skip
    assert float((out[6] == 30).float().mean()) > 0.9  # (nearly) every pixel hits the cap
    for name in ("depth", "alpha", "normal", "median_depth", "features"):
        torch.testing.assert_close(getattr(o_cmp, name), getattr(o_ref, name), rtol=1e-9, atol=1e-9, msg=name)
    for a, b in zip(g_cmp, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-8 * float(b.abs().max()))


INFERENCE_CASES = [("room", 190, 5, 1500.0), ("room", 150, 6, 200.0), ("confetti", 40, 7, 300.0)]


@pytest.mark.parametrize("kind,P,seed,lam", INFERENCE_CASES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_inference_only_forward_matches(
    compiled: None, kind: str, P: int, seed: int, lam: float, dtype: torch.dtype
) -> None:
    """Without features and without grad the CPU op takes its inference path: no contributor buffers, and
    rows whose lists hold at most one entry composited together.  Its maps must equal the training
    path's (same op, buffers saved for backward) bit for bit, and the reference's (float64 to 1e-9)."""
    scene = (confetti if kind == "confetti" else room)(P, seed, dtype=dtype)
    args = (scene["centers"], scene["quats"], scene["radii"], scene["K"], scene["T"], scene["H"], scene["W"])
    with torch.no_grad():
        o_inf = render_primitives(*args, lambda_edge=lam, backend="compiled")
        o_ref = render_primitives(*args, lambda_edge=lam, backend="reference")
    leaves = [t.clone().requires_grad_() for t in args[:3]]
    o_train = render_primitives(*leaves, *args[3:], lambda_edge=lam, backend="compiled")
    for name in ("depth", "alpha", "normal", "median_depth", "prim_id"):
        assert torch.equal(getattr(o_inf, name), getattr(o_train, name).detach()), name
    assert int((o_inf.prim_id >= 0).sum()) > 0.3 * scene["H"] * scene["W"]
    if dtype == torch.float64:
        assert bool((o_inf.prim_id == o_ref.prim_id).all())
        for name in ("depth", "alpha", "normal", "median_depth"):
            torch.testing.assert_close(getattr(o_inf, name), getattr(o_ref, name), rtol=1e-9, atol=1e-9)
    else:
        assert float((o_inf.prim_id == o_ref.prim_id).float().mean()) >= 0.999


def test_inference_only_outputs_have_no_backward_buffers(compiled: None) -> None:
    """need_backward=False: the contributor counts and ids are not allocated (they are what the backward
    reads; writing them would cost memory traffic on every inference render)."""
    from plana3r_ext.common import intrinsics_tuple, to_camera_frame

    scene = room(120, 8, dtype=torch.float32)
    c, axes = to_camera_frame(scene["centers"], scene["quats"], scene["T"])
    frames = axes.transpose(-1, -2).contiguous()
    feats = c.new_zeros(c.shape[0], 0)
    K, H, W = scene["K"], scene["H"], scene["W"]
    common = (c, frames, scene["radii"], feats, *intrinsics_tuple(K), H, W, 1500.0, False)
    inf = torch.ops.plana3r.rasterize_fwd(*common, False)
    train = torch.ops.plana3r.rasterize_fwd(*common, True)
    assert inf[6].numel() == 0 and inf[7].numel() == 0
    assert tuple(train[6].shape) == (H, W) and int(train[6].max()) >= 1
    for a, b in zip(inf[:6], train[:6], strict=True):
        assert torch.equal(a, b)
