"""`plana3r bench render`: renderer speed, torch reference vs compiled op, on room-from-inside layouts.

For P = 768, 1417, 3072 primitives at 512x384 (bench.room_layout) it times the forward
(depth, alpha, normal, median, prim_id) and forward+backward (random upstream gradients on every map,
gradients for centres, quaternions and radii) of both backends, and prints a table with the speed-ups.
Times are medians over repeats, after one warm-up call.  `--json FILE` writes
{"cases": [{"primitives", "height", "width", "reference_fwd_ms", "compiled_fwd_ms",
"reference_fwd_bwd_ms", "compiled_fwd_bwd_ms"}, ...]}.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=None, help="write the results to this JSON file")
    parser.add_argument("--primitives", type=int, nargs="+", default=[768, 1417, 3072])
    parser.add_argument("--height", type=int, default=384)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=20, help="timed calls of the compiled backend")
    parser.add_argument("--reference-repeats", type=int, default=2, help="timed calls of the reference")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (the reference runs on the same device)")
    parser.add_argument(
        "--stat",
        choices=["median", "min"],
        default="median",
        help="statistic over repeats (min on a busy machine)",
    )


def _time_ms(
    fn: Callable[[], None], repeats: int, sync: Callable[[], None], stat: str
) -> tuple[float, float]:
    """(wall ms, process CPU ms) of one call: the median or minimum over `repeats`, after a warm-up."""
    fn()  # warm-up (first-call costs: extension load, allocator)
    sync()
    wall, cpu = [], []
    for _ in range(max(1, repeats)):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        sync()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    pick = statistics.median if stat == "median" else min
    return pick(wall), pick(cpu)


def run(args: argparse.Namespace) -> int:
    import torch

    device = torch.device(args.device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    machine = _print_header(args, device)
    timed = [_time_case(P, args, device, sync) for P in args.primitives]
    cases, cpu_ms = [row for row, _ in timed], [cpu for _, cpu in timed]
    _print_table(cases, cpu_ms)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"machine": machine, "cases": cases}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def _print_header(args: argparse.Namespace, device) -> dict:
    """Load the extension and print the machine, the settings and the build: the machine dict (for --json)."""
    import torch
    from plana3r_ext.isa import chosen_isa
    from plana3r_ext.loader import load

    from bench.machine import header_line, machine_info

    info = load()
    machine = {**machine_info(), "ext_isa": chosen_isa()}
    print(header_line(machine))
    threads = torch.get_num_threads()
    print(
        f"renderer bench: {args.width}x{args.height}, device {device}, torch threads {threads}, "
        f"statistic {args.stat}, load average {os.getloadavg()[0]:.1f}"
    )
    print(f"native extension: {info.directory} (CPU code built for {machine['ext_isa']})")
    return machine


def _time_case(P: int, args: argparse.Namespace, device, sync: Callable[[], None]) -> tuple[dict, dict]:
    """One room layout of P primitives: (the JSON row of wall times, the CPU times), both backends, forward
    and forward+backward."""
    import torch

    from bench.room_layout import room_scene
    from plana3r_core.render import render_primitives

    s = room_scene(P, height=args.height, width=args.width, seed=0)
    leaves = [t.to(device) for t in (s.centers, s.quats, s.radii)]
    K, T = s.K.to(device), s.T_cam_from_world.to(device)
    gen = torch.Generator().manual_seed(1)
    up = [
        torch.randn(shape, generator=gen).to(device)
        for shape in ((3, s.height, s.width), (3, s.height, s.width))
    ]

    def forward(backend: str) -> None:
        with torch.no_grad():
            render_primitives(*leaves, K, T, s.height, s.width, backend=backend)

    def forward_backward(backend: str) -> None:
        xs = [t.detach().requires_grad_() for t in leaves]
        o = render_primitives(*xs, K, T, s.height, s.width, backend=backend)
        maps = torch.stack([o.depth, o.alpha, o.median_depth])
        loss = (maps * up[0]).sum() + (o.normal * up[1]).sum()
        loss.backward()

    row = {"primitives": P, "height": args.height, "width": args.width}
    timed = {
        "reference_fwd_ms": (lambda: forward("reference"), args.reference_repeats),
        "compiled_fwd_ms": (lambda: forward("compiled"), args.repeats),
        "reference_fwd_bwd_ms": (lambda: forward_backward("reference"), args.reference_repeats),
        "compiled_fwd_bwd_ms": (lambda: forward_backward("compiled"), args.repeats),
    }
    cpu = {}
    for key, (fn, reps) in timed.items():
        row[key], cpu[key] = (round(v, 3) for v in _time_ms(fn, reps, sync, args.stat))
    return row, cpu


def _print_table(cases: list[dict], cpu_ms: list[dict]) -> None:
    head = (
        f"{'P':>6} | {'ref fwd ms':>10} | {'cmp fwd ms':>10} | {'speed-up':>8} | {'cmp fps':>7} | "
        f"{'ref f+b ms':>10} | {'cmp f+b ms':>10} | {'speed-up':>8} | {'cmp fps':>7} | "
        f"{'cmp fwd CPU ms':>14} | {'cmp f+b CPU ms':>14}"
    )
    print(head)
    print("-" * len(head))
    for c, cpu in zip(cases, cpu_ms, strict=True):
        rf, cf, rb, cb = (c[k] for k in ("reference_fwd_ms", "compiled_fwd_ms", "reference_fwd_bwd_ms",
                                           "compiled_fwd_bwd_ms"))  # fmt: skip
        print(
            f"{c['primitives']:>6} | {rf:>10.1f} | {cf:>10.2f} | {rf / cf:>7.0f}x | {1e3 / cf:>7.0f} | "
            f"{rb:>10.1f} | {cb:>10.2f} | {rb / cb:>7.0f}x | {1e3 / cb:>7.0f} | "
            f"{cpu['compiled_fwd_ms']:>14.2f} | {cpu['compiled_fwd_bwd_ms']:>14.2f}"
        )
