"""The compiled op's self-check: one small scene, rendered by the compiled op and by the torch reference.

    result = self_check("cpu")          # or "cuda"
    result.ok, result.message()

Two rectangles (one fronto-parallel, one tilted) in a 80x60 view, float32, forward and backward.  The check
passes when the maps (depth, alpha, normal) agree within MAP_TOL, the gradients of centres, quaternions and
radii within GRAD_TOL (relative to the largest reference gradient), `prim_id` is equal everywhere, and the
fronto-parallel square covers its centre pixel (so two empty renders do not pass).  It catches a build
that loads but computes wrong results on a device (e.g. a CUDA build without kernels for the GPU).

The one owner of this scene and its tolerances: `plana3r build-ext` (`plana3r_ext.build`) and the worker's
start-up check both call `self_check`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

MAP_TOL = 1e-4  # max |compiled - reference| over depth, alpha and normal
GRAD_TOL = 1e-3  # max |compiled - reference| / max |reference| per gradient
HEIGHT, WIDTH = 60, 80
LAMBDA_EDGE = 200.0
CENTRE_PIXEL = (29, 40)  # (row, col) where the first rectangle's centre projects


@dataclass(frozen=True)
class SelfCheck:
    device: str
    map_diff: float
    grad_diff: float
    same_ids: bool
    coverage: float  # compiled alpha at CENTRE_PIXEL
    compiled_ms: float  # compiled forward + backward, first call on this device included

    @property
    def ok(self) -> bool:
        return self.map_diff < MAP_TOL and self.grad_diff < GRAD_TOL and self.same_ids and self.coverage > 0.5

    def message(self) -> str:
        return (
            f"self-check on {self.device}: max |compiled - reference| = {self.map_diff:.2e} (maps), "
            f"{self.grad_diff:.2e} (relative grads), prim_id {'equal' if self.same_ids else 'DIFFERENT'}, "
            f"centre coverage {self.coverage:.2f}; compiled fwd+bwd {self.compiled_ms:.1f} ms -> "
            f"{'OK' if self.ok else 'FAILED'}"
        )


def _scene(device: str):
    import torch

    dt = torch.float32
    centers = torch.tensor([[0.0, 0.0, 2.0], [0.3, 0.1, 3.0]], dtype=dt, device=device)
    quats = torch.tensor([[0.0, 1.0, 0.0, 0.0], [0.1, 0.97, 0.05, -0.2]], dtype=dt, device=device)
    radii = torch.tensor([[0.5, 0.4], [0.6, 0.6]], dtype=dt, device=device)
    K = torch.tensor([[100.0, 0, 40], [0, 110.0, 29], [0, 0, 1]], dtype=dt, device=device)
    T = torch.eye(4, dtype=dt, device=device)
    return centers, quats, radii, K, T


def self_check(device: str) -> SelfCheck:
    """Render the scene on `device` with both implementations and compare (raises only if the op cannot
    be loaded: `plana3r_ext.loader.ExtensionBuildError`)."""
    import torch
    from plana3r_ext.ops import rasterize
    from plana3r_ext.reference import rasterize_reference

    centers, quats, radii, K, T = _scene(device)
    outs, grads, ms = [], [], 0.0
    for fn in (rasterize, rasterize_reference):
        c, q, r = (t.clone().requires_grad_() for t in (centers, quats, radii))
        start = time.perf_counter()
        with torch.enable_grad():  # callers may run under no_grad
            o = fn(c, q, r, K, T, HEIGHT, WIDTH, lambda_edge=LAMBDA_EDGE)
            (o.depth.sum() + o.alpha.sum() + o.normal.sum()).backward()
        if fn is rasterize:
            ms = (time.perf_counter() - start) * 1e3
        outs.append(o)
        grads.append((c.grad, q.grad, r.grad))
    compiled, reference = outs
    map_diff = max(
        float((getattr(compiled, k) - getattr(reference, k)).detach().abs().max())
        for k in ("depth", "alpha", "normal")
    )
    grad_diff = max(
        float((a - b).abs().max() / b.abs().max().clamp_min(1e-6)) for a, b in zip(*grads, strict=True)
    )
    return SelfCheck(
        device=device,
        map_diff=map_diff,
        grad_diff=grad_diff,
        same_ids=bool((compiled.prim_id == reference.prim_id).all()),
        coverage=float(compiled.alpha[CENTRE_PIXEL].detach()),
        compiled_ms=ms,
    )
