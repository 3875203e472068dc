"""The product's floor plan on synthetic rooms of known size: photos rendered by the generator, the whole
pipeline (tiny model, true K, the room stage: gravity, snapping, kinds), a scale hint, then room/layout.py.

    python scripts/research/layout_probe.py --seeds 3 11 --views 2 8 --hint baseline
    python scripts/research/layout_probe.py --seeds 3 11 --views 2 --hint door   # --known-distance on a door
    python scripts/research/layout_probe.py --seeds 3 --views 2 --hint none      # the network's scale

Per room and view count: the room walls the plan closes (a corner at both ends) against the room's true
lengths, the corner angles against 90°, the floor area against Lx·Ly, and what the plan lacks (its warning).
The cameras are tests/room/layout_rooms.py's (tilted, rolled); 256x192 photos, shading and procedural
textures of `data/shading.py`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "room"))

from layout_rooms import pair_cameras, ring_cameras, room  # noqa: E402

from plana3r_core.data.synthetic import render_view  # noqa: E402
from plana3r_core.model import load_model  # noqa: E402
from plana3r_core.options import KnownDistance, ReconstructOptions, ScaleHint  # noqa: E402
from plana3r_core.pipeline import reconstruct  # noqa: E402
from plana3r_core.room.layout import room_layout  # noqa: E402

H, W = 192, 256
HFOV = 75.0


def _intrinsics() -> np.ndarray:
    f = (W / 2) / math.tan(math.radians(HFOV) / 2)
    return np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])


def door_pixels(scene, T_wc: np.ndarray, K: np.ndarray):
    """The two jambs of a door seen by the camera at 1 m height: pixels (p, q) and the door's true width."""
    R = np.asarray(scene.axis_u)
    V = np.asarray(scene.axis_v)
    C = np.asarray(scene.centers)
    half = np.asarray(scene.half)
    jambs = [i for i in range(len(C)) if abs(V[i][2]) > 0.99 and abs(R[i][2]) < 0.01
             and abs(C[i][2] - half[i][1]) < 1e-6 and half[i][0] < 0.2]  # fmt: skip
    T_cw = np.linalg.inv(T_wc)
    for a in jambs:
        for b in jambs:
            if b <= a or abs(R[a] @ R[b]) < 0.99 or abs(half[a][0] - half[b][0]) > 1e-9:
                continue
            # the jambs' edges on the wall face: centre + inward * depth / 2 (u is the inward axis)
            ea = C[a] + R[a] * half[a][0]
            eb = C[b] + R[b] * half[b][0]
            if abs((ea - eb) @ R[a]) > 0.02:  # the other edge (u pointed outward)
                ea, eb = C[a] - R[a] * half[a][0], C[b] - R[b] * half[b][0]
            width = float(np.linalg.norm((ea - eb)[:2]))
            if not 0.7 < width < 1.1:
                continue
            px = []
            for e in (ea, eb):
                X = T_cw[:3, :3] @ np.array([e[0], e[1], 1.0]) + T_cw[:3, 3]
                if X[2] <= 0.3:
                    break
                u = K @ X
                px.append(u[:2] / u[2])
            if len(px) == 2 and all(0 <= p[0] < W and 0 <= p[1] < H for p in px):
                return px[0], px[1], width
    return None


def run(seed: int, n_views: int, hint: str, model) -> dict:
    scene = room(seed)
    cams = ring_cameras(scene, n_views) if n_views > 2 else pair_cameras(scene)
    K = _intrinsics()
    rng = np.random.default_rng(seed)
    images = []
    for T in cams:
        v = render_view(scene, K, T, H, W, rng)
        images.append((v["rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
    scale = None
    if hint == "baseline":
        base = [float(np.linalg.norm(cams[k + 1][:3, 3] - cams[k][:3, 3])) for k in range(len(cams) - 1)]
        scale = ScaleHint(baseline_m=base if len(base) > 1 else base[0])
    elif hint == "door":
        door = door_pixels(scene, cams[0], K)
        if door is None:
            return {"seed": seed, "views": n_views, "hint": hint, "skip": "no door in view 1"}
        p, q, width = door
        scale = ScaleHint(known_distance=KnownDistance(view=0, p=list(p), q=list(q), distance_m=width))
    options = ReconstructOptions(model="tiny", outputs=["json", "floorplan"], scale=scale)
    recon = reconstruct(images, [K] * len(images), model, options)
    plan = room_layout(recon)
    Lx, Ly, _ = scene.room
    errs, angles = [], []
    for w in plan.walls:
        if not w.closed:
            continue
        truth = Ly if abs(w.normal[0]) > abs(w.normal[1]) else Lx
        errs.append((w.length_m - truth) / truth)
    for c in plan.corners:
        angles.append(c.angle_deg - 90.0)
    kinds = {k: sum(p.kind == k for p in recon.planes) for k in ("floor", "wall", "ceiling", "other")}
    return {
        "seed": seed, "views": n_views, "hint": hint, "scale_source": plan.scale_source,
        "gravity": f"{plan.gravity_source}", "kinds": kinds, "walls": len(plan.walls), "closed": len(errs),
        "len_err_pct": [round(100 * e, 1) for e in errs], "corner_dev_deg": [round(a, 1) for a in angles],
        "floor_area_err_pct": round(100 * (plan.floor_area_m2 / (Lx * Ly) - 1), 1),
        "floor_seen_m2": round(plan.floor_seen_m2, 2), "room_m2": round(Lx * Ly, 2), "warning": plan.warning,
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 11])
    ap.add_argument("--views", type=int, nargs="+", default=[2, 8])
    ap.add_argument("--hint", choices=["baseline", "door", "none"], default="baseline")
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = load_model("tiny", None, "cpu")
    for seed in args.seeds:
        for n in args.views:
            sys.stdout.write(f"{run(seed, n, args.hint, model)}\n")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
