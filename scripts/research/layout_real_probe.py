"""The product's floor plan on windows of real views (true K, the true baselines as hints), against walls
fitted to view 1's true depth (`evaluation/gt_planes.py`).

    python scripts/research/layout_real_probe.py \\
        --set ../shared/data/real/hololens_dvmvs/000:100 \\
        --set ../shared/data/real/tum_fr3_long_office/fr3_long_office_household:0 --views 8 --windows 2

Per window: the gravity source, the planes' kinds, the plan's walls and how many are closed, the floor seen,
and the angle of each plan wall's normal to the nearest vertical true plane of view 1 (a true plane whose
normal is within 20° of horizontal, against view 1's true floor normal), median per window; gravity's up
against that floor normal; and the same with no hint
(`--hint none`: the network's scale). Frame selection as scripts/research/nview_eval.py (`frames`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))

from nview_eval import frames  # noqa: E402


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)), 0.0, 1.0))))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--set", action="append", required=True, help="SCENE_DIR[:SKIP]")
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--windows", type=int, default=2)
    ap.add_argument("--min-step-m", type=float, default=0.05)
    ap.add_argument("--hint", choices=["baseline", "none"], default="baseline")
    ap.add_argument(
        "--svg", type=Path, default=None, help="write each window's floorplan.svg into this folder"
    )
    args = ap.parse_args()

    import torch

    from plana3r_core.data.real import load_scene
    from plana3r_core.evaluation.gt_planes import gt_planes, true_floor_normal
    from plana3r_core.export.floorplan import floorplan_svg
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions, ScaleHint
    from plana3r_core.pipeline import reconstruct
    from plana3r_core.room.layout import room_layout

    torch.set_num_threads(1)
    model = load_model("tiny", device="cpu")
    for spec in args.set:
        path, _, skip = spec.partition(":")
        scene = load_scene(path)
        ids = frames(scene, int(skip or 0), args.min_step_m)
        name = Path(path).parent.name
        n = args.views
        for start in range(0, min(len(ids) - n + 1, n * args.windows), n):
            win = ids[start : start + n]
            data = [scene.read(f) for f in win]
            images, depth1, Ks = [d[0] for d in data], data[0][1], [d[2] for d in data]
            T_w = [scene.frames[f].T_world_from_cam for f in win]
            base = [float(np.linalg.norm(T_w[k + 1][:3, 3] - T_w[k][:3, 3])) for k in range(n - 1)]
            scale = ScaleHint(baseline_m=base) if args.hint == "baseline" else None
            recon = reconstruct(
                images, Ks, model, ReconstructOptions(outputs=["json", "floorplan"], scale=scale)
            )
            plan = room_layout(recon)
            if args.svg is not None and (svg := floorplan_svg(plan)) is not None:
                args.svg.mkdir(parents=True, exist_ok=True)
                (args.svg / f"{name}_{win[0]}_{args.hint}.svg").write_bytes(svg)
            # true vertical planes of view 1 (camera 1's frame): up is the true floor normal of view 1
            gt = gt_planes(depth1, Ks[0]) if depth1 is not None else None
            up_1 = true_floor_normal(depth1, Ks[0]) if depth1 is not None else None
            sin20 = np.sin(np.radians(20))
            walls_gt = [] if gt is None or up_1 is None else [m for m in gt.normals if abs(m @ up_1) < sin20]
            R = plan.T_world_from_1[:3, :3]
            errs = []
            for w in plan.walls:
                n1 = R.T @ np.array([w.normal[0], w.normal[1], 0.0])
                if walls_gt:
                    errs.append(min(_angle_deg(n1, m) for m in walls_gt))
            kinds = {k: sum(p.kind == k for p in recon.planes) for k in ("floor", "wall", "ceiling", "other")}
            grav = recon.gravity
            up_err = None if grav is None or up_1 is None else _angle_deg(np.asarray(grav.up), up_1)
            row = {
                "set": name, "frames": f"{win[0]}..{win[-1]}", "hint": args.hint,
                "gravity": plan.gravity_source,
                "up_err_deg": None if up_err is None else round(up_err, 1), "kinds": kinds,
                "walls": len(plan.walls), "closed": sum(w.closed for w in plan.walls),
                "wall_lengths_m": [round(w.length_m, 2) for w in plan.walls],
                "true_walls_view1": len(walls_gt),
                "wall_angle_err_median_deg": round(float(np.median(errs)), 1) if errs else None,
                "floor_seen_m2": round(plan.floor_seen_m2, 2), "warning": plan.warning,
            }  # fmt: skip
            sys.stdout.write(f"{row}\n")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
