"""N views: pair-by-pair chaining against the one bundle adjustment (docs/quality.md, "N views").

Cuts windows of N consecutive posed frames out of each real scene (`--sets`, the scene.json layout of
../shared/data/real), reconstructs each window with the shipped pipeline twice, `bundle=false` (today's chain:
each pair its own metric scale) and `bundle=true` (plana3r_core.twoview.bundle), and compares the camera
trajectories T_1_from_k with the ground truth (plana3r_core.metrics.trajectory):

* ATE: RMSE of the camera centres after a similarity (Umeyama, with scale) alignment, metres;
* scale: the fitted similarity's scale s (ground truth = s x prediction); the table gives the median
  |s - 1| (0.10 = 10 % off metric) and the median s (bias); length ratio: predicted / true path length;
* rotation: mean rotation error of the views (camera 1 is the identity in both).

Baselines in the same run: the network's own poses chained (`pose=network`), classical SIFT + essential
matrix chained with unit steps (`evaluation.baselines.sift_essential_pose`; no metric scale: ATE only) and
the trivial "no motion" trajectory (identity poses: ATE = the centres' spread about their mean).

Frame selection: posed frames in file order, the first `--skip` of a set dropped (HoloLens: 100, its frames
0-89 are in the training split), then a frame kept only when its centre is at least `--min-step-m` from the
last kept one (TUM fr3's first frames are 1-2 mm apart). Windows: N consecutive kept frames, a new window
every N frames (no overlap).

    nice -n 10 python scripts/research/nview_eval.py --threads 1 \
        --set ../shared/data/real/hololens_dvmvs/000:100 \
        --set ../shared/data/real/tum_fr3_long_office/fr3_long_office_household:0 \
        --views 4,6,8 --json nview.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def frames(scene, skip: int, min_step: float) -> list[str]:
    ids = [f.id for f in scene.frames.values() if f.T_world_from_cam is not None][skip:]
    kept: list[str] = []
    for fid in ids:
        c = scene.frames[fid].T_world_from_cam[:3, 3]
        if not kept or np.linalg.norm(c - scene.frames[kept[-1]].T_world_from_cam[:3, 3]) >= min_step:
            kept.append(fid)
    return kept


def classical_chain(images, K) -> list[np.ndarray] | None:
    from plana3r_core.evaluation.baselines import sift_essential_pose

    out = [np.eye(4)]
    for a, b in zip(images[:-1], images[1:], strict=True):
        p = sift_essential_pose(a, b, K, K)
        if p.T_1_from_2 is None:
            return None
        out.append(out[-1] @ p.T_1_from_2)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", action="append", required=True, help="SCENE_DIR[:SKIP] (repeatable)")
    ap.add_argument("--views", default="4,6,8", help="window sizes N (comma-separated)")
    ap.add_argument("--min-step-m", type=float, default=0.05)
    ap.add_argument("--model", default="tiny")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    import torch

    from plana3r_core.data.real import load_scene
    from plana3r_core.metrics.trajectory import trajectory_errors
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    torch.set_num_threads(args.threads)
    model = load_model(args.model, device="cpu")
    rows = []
    for spec in args.set:
        path, _, skip = spec.partition(":")
        scene = load_scene(path)
        ids = frames(scene, int(skip or 0), args.min_step_m)
        name = Path(path).parent.name
        sys.stderr.write(f"{name}: {len(ids)} frames\n")
        for n in (int(x) for x in args.views.split(",")):
            for start in range(0, len(ids) - n + 1, n):
                win = ids[start : start + n]
                data = [scene.read(f) for f in win]
                images, Ks = [d[0] for d in data], [d[2] for d in data]
                T_w = [scene.frames[f].T_world_from_cam for f in win]
                gt = [np.linalg.inv(T_w[0]) @ T for T in T_w]
                row = {"set": name, "n": n, "frames": win}
                for mode, opts in (
                    ("chain", ReconstructOptions(refine=False, bundle=False)),
                    ("bundle", ReconstructOptions(refine=False, bundle=True)),
                    ("network", ReconstructOptions(refine=False, pose="network")),
                ):
                    t0 = time.perf_counter()
                    r = reconstruct(images, Ks, model, opts)
                    e = trajectory_errors([v.T_1_from_k for v in r.views], gt)
                    row[mode] = {**e.__dict__, "s": time.perf_counter() - t0}
                    if mode == "bundle":
                        row["bundle_report"] = r.bundle
                        row["pose_sources"] = [v.extras["twoview"]["pose_source"] for v in r.views[1:]]
                cl = classical_chain(images, Ks[0])
                row["classical"] = trajectory_errors(cl, gt).__dict__ if cl is not None else None
                row["identity"] = trajectory_errors([np.eye(4)] * n, gt).__dict__
                rows.append(row)
                b = row["bundle_report"]
                sys.stderr.write(
                    f"{name} n={n} {win[0]}..: ATE chain {row['chain']['ate_m']:.3f} bundle "
                    f"{row['bundle']['ate_m']:.3f} | s chain {row['chain']['scale']:.3f} bundle "
                    f"{row['bundle']['scale']:.3f} | {b['status']}: {b['reason']}\n"
                )
    sys.stdout.write(format_table(rows) + "\n")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


def _med(rows, mode, key, f=lambda x: x) -> str:
    v = [f(r[mode][key]) for r in rows if r.get(mode) is not None]
    return f"{np.median(v):.3f}" if v else "—"


def format_table(rows: list[dict]) -> str:
    out = [
        "| set | N | windows | BA used | method | ATE median (m) | ATE mean (m) | |s−1| median | s median "
        "| length ratio median | rotation median (°) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, n in sorted({(r["set"], r["n"]) for r in rows}):
        sel = [r for r in rows if r["set"] == name and r["n"] == n]
        used = sum(r["bundle_report"]["status"] == "adjusted" for r in sel)
        for mode, label in (
            ("chain", "chained pairs (bundle=false)"),
            ("bundle", "bundle adjustment (bundle=true)"),
            ("network", "network poses chained"),
            ("classical", "SIFT + essential chained (unit steps)"),
            ("identity", "identity (no motion)"),
        ):
            metric = mode in ("chain", "bundle", "network")
            ate = [r[mode]["ate_m"] for r in sel if r.get(mode) is not None]
            out.append(
                f"| {name} | {n} | {len(sel)} | {used} | {label} | {_med(sel, mode, 'ate_m')} | "
                f"{np.mean(ate):.3f} | "
                f"{_med(sel, mode, 'scale', lambda s: abs(s - 1)) if metric else '—'} | "
                f"{_med(sel, mode, 'scale') if metric else '—'} | "
                f"{_med(sel, mode, 'length_ratio') if metric else '—'} | "
                f"{_med(sel, mode, 'rotation_deg') if mode != 'identity' else '—'} |"
            )
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
