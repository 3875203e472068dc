"""`plana3r bench planes [--json FILE]`: merge + segmentation + export timings on ~6k primitives.

Scene: `scenes.large_scene()` (a room corner plus 6 boxes, two overlapping views' worth of noisy
primitives, ~5.9k rectangles), two 640x480 views.  Each stage is run `--repeat` times after one warm-up;
the median (with --stat min: the fastest) wall time is reported.  The id render is timed with the
compiled renderer and, as the baseline in the same run, against the PyTorch reference renderer on view 1 at
a quarter of the size; the total is compared with the 150 ms goal.  `write_artifacts` writes into a new
directory each run, as a job does.  Process CPU time is printed next to wall time: on a shared machine
wall time is inflated by the load (printed), CPU time much less so.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.machine import header_line, machine_info

GOAL_MS = 150.0


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per stage (median reported)")
    parser.add_argument("--primitives", type=int, default=6000, help="approximate primitive count")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument(
        "--stat", choices=["median", "min"], default="median", help="per-stage statistic over the runs"
    )
    parser.add_argument("--no-baseline", action="store_true", help="skip the reference-renderer baseline")


def _views(width: int, height: int):
    import numpy as np

    from plana3r_core.reconstruction import ViewResult

    f = 0.9 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    T2 = np.eye(4)
    a = np.deg2rad(4)
    T2[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T2[:3, 3] = [0.3, 0.0, 0.1]
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    out = []
    for k, T in enumerate([np.eye(4), T2]):
        z = np.zeros((height, width), np.float32)
        # photo-like content (smooth shading + sensor noise), so PNG sizes and times are realistic
        base = np.stack(
            [128 + 60 * np.sin(xx / 37 + k), 120 + 50 * np.cos(yy / 23), 110 + 40 * np.sin((xx + yy) / 51)],
            -1,
        )
        img = np.clip(base + rng.normal(0, 4, base.shape), 0, 255).astype(np.uint8)
        out.append(ViewResult(k, width, height, K, T, img, z, np.zeros((height, width, 3), np.float32), z))
    return out


def _time_ms(fn, repeat: int, stat: str) -> tuple[float, float]:
    """(wall ms, process CPU ms) of fn: median or min over `repeat` runs after a warm-up."""
    fn()  # warm-up
    walls, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append((time.perf_counter() - t0) * 1e3)
        cpus.append((time.process_time() - c0) * 1e3)
    pick = min if stat == "min" else statistics.median
    return pick(walls), pick(cpus)


Timing = tuple[float, float]  # (wall ms, process CPU ms)


@dataclass
class _Bench:
    """The benchmark input, merged and labelled once (as a job would have it before export)."""

    args: argparse.Namespace
    prims: Any
    views: list
    options: Any
    recon: Any
    merged: Any
    T_k_from_1: list

    def timed(self, fn: Callable[[], object]) -> Timing:
        return _time_ms(fn, self.args.repeat, self.args.stat)

    def render(self, backend: str | None) -> list:
        """The id render of every view."""
        from plana3r_core.planes.segment import render_prim_ids

        return [
            render_prim_ids(self.merged, v.K, T, v.height, v.width, backend)
            for v, T in zip(self.views, self.T_k_from_1, strict=True)
        ]

    def label(self, ids: list) -> None:
        """Labels, depth and normal maps of every view from its id render."""
        from plana3r_core.planes.segment import segment_view

        for v, pid in zip(self.views, ids, strict=True):
            seg = segment_view(v, self.merged, self.options.min_mask_px, prim_id=pid)
            v.labels, v.plane_depth, v.plane_normal = seg.labels, seg.depth, seg.normal


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(args.threads)
    case = _prepare(args)
    ids = case.render(None)
    case.label(ids)
    write_ms = _time_write_artifacts(case)
    rows: list[tuple[str, Timing]] = [
        ("merge", case.timed(lambda: _merge(case))),
        ("render ids (compiled, 2 views)", case.timed(lambda: case.render(None))),
        ("labels + depth/normal maps", case.timed(lambda: case.label(ids))),
        ("export: write_artifacts", write_ms),
    ]
    parts = _export_parts(case)
    result = _report(case, rows, parts)
    if not args.no_baseline:
        result["baseline"] = _baseline(case)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


def _prepare(args: argparse.Namespace) -> _Bench:
    """The scene (`scenes.large_scene`), two views, and the merge a job would have done."""
    import numpy as np

    from bench import scenes
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.reconstruction import Reconstruction

    prims = scenes.large_scene(args.primitives)
    views = _views(args.width, args.height)
    options = ReconstructOptions()
    recon = Reconstruction(model="bench", views=views, primitives=prims)
    case = _Bench(args, prims, views, options, recon, None, [np.linalg.inv(v.T_1_from_k) for v in views])
    case.merged = _merge(case)
    recon.planes, recon.primitive_plane, recon.plane_primitives = (
        case.merged.planes, case.merged.primitive_plane, case.merged.flattened,
    )  # fmt: skip
    return case


def _merge(case: _Bench):
    from plana3r_core.planes.merge import merge_primitives

    return merge_primitives(case.prims, case.options.merge)


def _time_write_artifacts(case: _Bench) -> Timing:
    from plana3r_core.export import write_artifacts

    with tempfile.TemporaryDirectory() as tmp:
        # every run writes into a new directory, as every job does (replacing the previous run's files
        # would add the kernel's cost of freeing them, ~3 ms CPU here, which a job never pays)
        runs = itertools.count()
        return case.timed(lambda: write_artifacts(case.recon, Path(tmp) / f"run{next(runs)}", case.options))


def _export_parts(case: _Bench) -> list[tuple[str, Timing]]:
    """Each deliverable's encoder alone."""
    from plana3r_core.export import glb, images, ply, summary

    def pngs() -> None:
        for v in case.views:
            images.overlay_png(v.image, v.labels)
            images.labels_png(v.labels)
            images.depth_png(v.plane_depth)
            images.normal_png(v.plane_normal)

    return [
        ("scene.glb", case.timed(lambda: glb.export_glb(case.recon))),
        ("primitives.ply", case.timed(lambda: ply.ply_bytes(case.prims, case.merged.primitive_plane))),
        ("view PNGs (4 x 2 views)", case.timed(pngs)),
        ("result.json", case.timed(lambda: summary.summary_json(case.recon))),
    ]


def _report(case: _Bench, rows: list[tuple[str, Timing]], parts: list[tuple[str, Timing]]) -> dict:
    """Print the table; the JSON result (without the baseline)."""
    args = case.args
    total = sum(w for _, (w, _) in rows)
    total_cpu = sum(c for _, (_, c) in rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    machine = machine_info()

    print(header_line(machine))
    print(f"plana3r bench planes: {len(case.prims)} primitives -> {len(case.merged.planes)} planes, "
          f"2 views {args.width}x{args.height}, {args.threads} threads, {args.stat} of {args.repeat}, "
          f"load average {load:.1f} on {os.cpu_count()} cores")  # fmt: skip
    print(f"{'stage':<36}{'wall ms':>9}{'cpu ms':>9}{'share':>7}")
    for name, (w, c) in rows:
        print(f"{name:<36}{w:>9.1f}{c:>9.1f}{w / total:>7.0%}")
    print(f"{'total (merge + segment + export)':<36}{total:>9.1f}{total_cpu:>9.1f}"
          f"   goal {GOAL_MS:.0f} ms: wall x{total / GOAL_MS:.2f}")  # fmt: skip
    print("export breakdown (each part alone, sequential):")
    for name, (w, c) in parts:
        print(f"  {name:<34}{w:>9.1f}{c:>9.1f}")
    return {
        "machine": machine,
        "primitives": len(case.prims),
        "planes": len(case.merged.planes),
        "views": [args.width, args.height, 2],
        "threads": args.threads,
        "repeat": args.repeat,
        "stat": args.stat,
        "load_average": load,
        "stages_ms": {k: {"wall": w, "cpu": c} for k, (w, c) in rows},
        "export_parts_ms": {k: {"wall": w, "cpu": c} for k, (w, c) in parts},
        "total_wall_ms": total,
        "total_cpu_ms": total_cpu,
        "goal_ms": GOAL_MS,
    }


def _baseline(case: _Bench) -> dict:
    """The PyTorch reference renderer on view 1 at a quarter of the size each way (the full size takes
    minutes), against the compiled renderer on the same input, in the same run."""
    import numpy as np

    from plana3r_core.planes.segment import render_prim_ids

    args, v = case.args, case.views[0]
    h, w_ = max(8, args.height // 4), max(8, args.width // 4)
    Ks = v.K.copy()
    Ks[:2] *= np.array([[w_ / args.width], [h / args.height]])

    def small(backend: str | None):
        return render_prim_ids(case.merged, Ks, case.T_k_from_1[0], h, w_, backend)

    comp_ms = case.timed(lambda: small(None))[0]
    t0 = time.perf_counter()
    ref = small("reference")
    ref_ms = (time.perf_counter() - t0) * 1e3
    agree = float(np.mean(ref == small(None)))
    print(f"baseline ({w_}x{h}, view 1): reference renderer {ref_ms:.0f} ms, compiled {comp_ms:.1f} ms "
          f"-> x{ref_ms / comp_ms:.0f}; prim_id agreement {agree:.4f}")  # fmt: skip
    return {"size": [w_, h], "reference_ms": ref_ms, "compiled_ms": comp_ms, "agreement": agree}
