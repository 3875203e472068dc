"""Research probe (Run 11): what the plane refinement costs per pair, by step count and working size.

Runs `pipeline.reconstruct` once on the bench pair (DeMoN `pair_00001`, K given, refinement on) to capture
the two views the refinement gets, then times `twoview.refine.refine_pair` on them (process CPU and wall ms,
median of 3) with the shipped settings, 6 steps, 0 steps, and the working long side 96 and 64, and prints the
torch profiler's top operators of one shipped call.

    OMP_NUM_THREADS=1 python scripts/research/refine_cost_probe.py [pair folder]
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch


def main(folder: Path) -> None:
    torch.set_num_threads(1)
    import plana3r_core.twoview.refine as refine
    from plana3r_core.inputs.photo import load_image
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    images = [load_image(f) for f in sorted((folder / "rgb").iterdir())[:2]]
    K = np.loadtxt(folder / "intrinsics.txt")
    captured = {}
    shipped = refine.refine_pair

    def spy(v1, v2, **kw):
        captured["views"] = (v1, v2)
        return shipped(v1, v2, **kw)

    refine.refine_pair = spy
    try:
        reconstruct(images, [K, K], load_model("tiny"), ReconstructOptions(refine=True))
    finally:
        refine.refine_pair = shipped
    v1, v2 = captured["views"]
    _say(f"primitives {len(v1.prims)} + {len(v2.prims)}, network image {tuple(v1.image.shape)}")
    for kw in ({}, {"steps": 6}, {"steps": 0}, {"long_side": 96}, {"long_side": 64}):
        cpu, wall = [], []
        for _ in range(3):
            c0, t0 = time.process_time(), time.perf_counter()
            _, _, info = shipped(v1, v2, **kw)
            cpu.append((time.process_time() - c0) * 1e3)
            wall.append((time.perf_counter() - t0) * 1e3)
        c, w = statistics.median(cpu), statistics.median(wall)
        _say(f"{kw or 'shipped'}: CPU {c:.0f} ms, wall {w:.0f} ms, loss {info['loss_first']:.3f} -> "
             f"{info['loss_last']:.3f} in {info['steps']} steps")  # fmt: skip
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        shipped(v1, v2)
    _say(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/real/demon_tum_rgbd/pair_00001"))
