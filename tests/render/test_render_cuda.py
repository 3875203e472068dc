"""CUDA runtime tests (skipped without a GPU by tests/conftest.py): the CUDA op against the reference on
CPU, forward and backward, float32 and float64, and the oracle's case A on the GPU."""

from __future__ import annotations

import pytest
import torch
from render_cases import QF
from test_render_compiled_vs_reference import CASES, confetti, room, run, upstream_for

from plana3r_core.render import render_primitives

pytestmark = pytest.mark.cuda


def _to(scene: dict, device: str) -> dict:
    return {k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("kind,P,seed,lam,hard", CASES)
def test_cuda_matches_reference(kind: str, P: int, seed: int, lam: float, hard: bool, dtype) -> None:
    scene = (confetti if kind == "confetti" else room)(P, seed, dtype=dtype)
    o_ref, _ = run(scene, "reference", lam, hard, None)
    up = upstream_for(o_ref, seed + 100)
    o_ref, g_ref = run(scene, "reference", lam, hard, up)
    o_gpu, g_gpu = run(_to(scene, "cuda"), "compiled", lam, hard, [u.cuda() for u in up])
    same = o_ref.prim_id == o_gpu.prim_id.cpu()
    assert float(same.float().mean()) >= (1.0 if dtype == torch.float64 else 0.999)
    tol = 1e-9 if dtype == torch.float64 else 1e-4  # float32 on the GPU contracts FMAs: ~1e-6 per value
    for name in ("depth", "alpha", "median_depth"):
        diff = (getattr(o_gpu, name).cpu() - getattr(o_ref, name)).abs()[same]
        assert float(diff.max()) < tol, name
    for name, a, b in zip(("centers", "quats", "radii", "features"), g_gpu, g_ref, strict=True):
        rel = float((a.cpu() - b).norm() / b.norm())
        assert rel < (1e-7 if dtype == torch.float64 else 2e-3), (name, rel)


def test_cuda_oracle_a() -> None:
    dev = "cuda"
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], device=dev)
    c = torch.tensor([[0.0, 0, 2]], device=dev)
    q = torch.tensor([QF], device=dev)
    r = torch.tensor([[0.5, 0.5]], device=dev)
    o = render_primitives(c, q, r, K, torch.eye(4, device=dev), 480, 640)
    assert int((o.alpha == 1).sum()) == 63001
    assert float(o.alpha[240, 446]) == pytest.approx(0.0049452, abs=1e-4)
    assert float(o.alpha[240, 447]) == 0.0
    assert float(o.alpha.double().sum()) == pytest.approx(63005.985, abs=0.1)
