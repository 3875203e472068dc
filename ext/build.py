"""`plana3r build-ext`: compile the native rasterizer ahead of time, say where it is cached, self-check it.

The self-check renders a small fronto-parallel square with the compiled op (CPU, and CUDA when available)
and compares it with the torch reference, forward and backward; the command fails (exit 1) if the build
fails or the results disagree.
"""

from __future__ import annotations

import argparse
import sys
import time


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--verbose", action="store_true", help="show the compiler output")
    parser.add_argument("--no-check", action="store_true", help="skip the self-check render")


def _self_check(device: str) -> tuple[bool, str]:
    import torch

    from plana3r_core.render import render_primitives

    dt = torch.float32
    centers = torch.tensor([[0.0, 0.0, 2.0], [0.3, 0.1, 3.0]], dtype=dt, device=device)
    quats = torch.tensor([[0.0, 1.0, 0.0, 0.0], [0.1, 0.97, 0.05, -0.2]], dtype=dt, device=device)
    radii = torch.tensor([[0.5, 0.4], [0.6, 0.6]], dtype=dt, device=device)
    K = torch.tensor([[100.0, 0, 40], [0, 110.0, 29], [0, 0, 1]], dtype=dt, device=device)
    T = torch.eye(4, dtype=dt, device=device)
    outs, grads = [], []
    for backend in ("compiled", "reference"):
        c, q, r = (t.clone().requires_grad_() for t in (centers, quats, radii))
        start = time.perf_counter()
        o = render_primitives(c, q, r, K, T, 60, 80, lambda_edge=200.0, backend=backend)
        (o.depth.sum() + o.alpha.sum() + o.normal.sum()).backward()
        outs.append((o, time.perf_counter() - start))
        grads.append((c.grad, q.grad, r.grad))
    (oc, tc), (orf, _) = outs
    diff = max(
        float((getattr(oc, k) - getattr(orf, k)).detach().abs().max()) for k in ("depth", "alpha", "normal")
    )
    gdiff = max(
        float((a - b).abs().max() / b.abs().max().clamp_min(1e-6)) for a, b in zip(*grads, strict=True)
    )
    same_ids = bool((oc.prim_id == orf.prim_id).all())
    ok = diff < 1e-4 and gdiff < 1e-3 and same_ids
    msg = (
        f"self-check on {device}: max |compiled - reference| = {diff:.2e} (maps), "
        f"{gdiff:.2e} (relative grads), "
        f"prim_id {'equal' if same_ids else 'DIFFERENT'}; compiled fwd+bwd {tc * 1e3:.1f} ms -> "
        f"{'OK' if ok else 'FAILED'}"
    )
    return ok, msg


def run(args: argparse.Namespace) -> int:
    import torch
    from plana3r_ext.loader import ExtensionBuildError, load

    try:
        info = load(verbose=args.verbose)
    except ExtensionBuildError as e:
        print(f"plana3r build-ext: {e}", file=sys.stderr)  # noqa: T201 (CLI output)
        return 1
    has_cuda = bool(torch.ops.plana3r.has_cuda())
    kind = "CPU + CUDA" if has_cuda else "CPU only"
    how = "compiled" if info.compiled else "loaded (cached build)"
    print(f"native extension {how}: {info.directory} ({kind}, {info.seconds:.1f} s)")  # noqa: T201
    if args.no_check:
        return 0
    devices = ["cpu"] + (["cuda"] if has_cuda and torch.cuda.is_available() else [])
    ok = True
    for device in devices:
        good, msg = _self_check(device)
        print(msg)  # noqa: T201
        ok &= good
    return 0 if ok else 1
