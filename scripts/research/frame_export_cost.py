"""What does options.frame `gravity` cost the export? scene.glb of a ~6000-primitive synthetic scene
(bench/scenes.large_scene) in each frame, alternating in one process, and the one move of the scene into
the gravity world that every exporter of a job shares (export/frame.py `ExportFrame.apply`).

    OMP_NUM_THREADS=1 python scripts/research/frame_export_cost.py
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch

from bench import scenes
from plana3r_core.export import glb
from plana3r_core.export.frame import export_frame
from plana3r_core.planes.merge import merge_primitives
from plana3r_core.reconstruction import Reconstruction, ViewResult
from plana3r_core.room.frame import Gravity

REPS = 15


def cpu_kind() -> str:
    with open("/proc/cpuinfo") as f:
        return next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "unknown")


def main() -> None:
    torch.set_num_threads(1)
    prims = scenes.large_scene(6000)
    m = merge_primitives(prims)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    z = np.zeros((480, 640), np.float32)
    v = ViewResult(0, 640, 480, K, np.eye(4), np.zeros((480, 640, 3), np.uint8), z, z[..., None], z)
    r = Reconstruction("synthetic", [v], prims, m.planes, m.primitive_plane, m.flattened)
    up = np.array([0.1, -0.95, -0.3])
    r.gravity = Gravity(up=up / np.linalg.norm(up), source="lines", floor_height_m=1.2)
    frames = {f: export_frame(r, f) for f in ("camera", "gravity")}
    t: dict[str, list[float]] = {f: [] for f in frames}
    move = []
    for _ in range(REPS):
        for f in frames:
            ef = export_frame(r, f)  # a fresh frame per job: the move is not cached across jobs
            t0 = time.perf_counter()
            glb.export_glb(r, frame=ef)
            t[f].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        frames["gravity"]._move(r)
        move.append(time.perf_counter() - t0)
    med = {f: 1e3 * float(np.median(x)) for f, x in t.items()}
    out = sys.stdout.write
    ratio = med["gravity"] / med["camera"]
    out(f"cpu: {cpu_kind()}, 1 thread; {len(prims)} primitives, {len(m.planes)} planes; medians of {REPS}\n")
    out("| step | camera | gravity | ratio |\n|---|---|---|---|\n")
    out(f"| export_glb (ms) | {med['camera']:.1f} | {med['gravity']:.1f} | {ratio:.2f} |\n")
    out(
        f"| the scene moved into the gravity world, once per job (ms) | 0 | {1e3 * np.median(move):.1f} | |\n"
    )


if __name__ == "__main__":
    main()
