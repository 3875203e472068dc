"""Research probe (Run 11): the compiled renderer's forward and forward + backward on `bench render`'s room
scene (P primitives, 512x384), without the slow reference, so that two checkouts can alternate quickly
(`PYTHONPATH=<other checkout's packages> python scripts/research/render_ab_probe.py`).

Prints one line: the extension's folder, torch threads, and per call min / median wall ms and min / median
process CPU ms over `--repeats` calls (after 3 warm-up calls).  On a shared machine the minimum and the CPU
time move much less with the load than the median wall time does.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--primitives", type=int, default=1417)
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from plana3r_ext.loader import load

    from bench.room_layout import room_scene
    from plana3r_core.render import render_primitives

    info = load()
    s = room_scene(args.primitives, height=384, width=512, seed=0)
    leaves = (s.centers, s.quats, s.radii)
    gen = torch.Generator().manual_seed(1)
    up = [torch.randn((3, s.height, s.width), generator=gen) for _ in range(2)]

    def fwd() -> None:
        with torch.no_grad():
            render_primitives(*leaves, s.K, s.T_cam_from_world, s.height, s.width)

    def fwd_bwd() -> None:
        xs = [t.detach().requires_grad_() for t in leaves]
        o = render_primitives(*xs, s.K, s.T_cam_from_world, s.height, s.width)
        maps = torch.stack([o.depth, o.alpha, o.median_depth])
        ((maps * up[0]).sum() + (o.normal * up[1]).sum()).backward()

    cells = [f"ext {info.directory.name} threads {args.threads}"]
    for name, fn in (("fwd", fwd), ("fwd+bwd", fwd_bwd)):
        for _ in range(3):
            fn()
        wall, cpu = [], []
        for _ in range(args.repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
        cells.append(f"{name} wall min {min(wall):.2f} med {statistics.median(wall):.2f} "
                     f"cpu min {min(cpu):.2f} med {statistics.median(cpu):.2f}")  # fmt: skip
    sys.stdout.write(" | ".join(cells) + "\n")


if __name__ == "__main__":
    main()
