"""Which depth-shape correction from the matches (plana3r_core/twoview/shape.py) lowers view 1's raw AbsRel,
with each GT scale hint, on every real set?  Reads the pairs cached by `depth_shape_cache.py`, applies the
pipeline's `_scale` step with the hint (evaluation/scale_hints.py), then each method on both views'
primitives, renders view 1 as the product does and scores it with `metrics.depth.depth_metrics`.

    nice -n 10 python scripts/research/depth_shape_probe.py --cache /tmp/i27d/cache --out probe.jsonl
    python scripts/research/depth_shape_probe.py --summary probe.jsonl

Methods: `today` (no correction: the one factor of the scale step), `factor+local` (slope 1, per-primitive
factors from the points on each primitive), `remap` (the log-depth remap only), `remap+local` (both),
`remap+local clamped` (both, the remap's factor held constant outside the points' depth range: the product's,
`twoview/shape.correct_view`; the variants are this probe's `correct_variant`), `local only` (per-primitive
factors, the others keep the scale step's), and
`oracle` (diagnostic, not a method: the log-log line fitted to the GT depth of the whole view, applied to the
depth map: the best any global remap could do).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

from plana3r_core import pipeline
from plana3r_core.evaluation.scale_hints import hint_from_gt
from plana3r_core.geometry import invert_pose
from plana3r_core.metrics.depth import depth_metrics
from plana3r_core.options import ScaleHint
from plana3r_core.twoview import shape

HINTS = ("none", "baseline", "known-distance")
METHODS = {
    "today": None,
    "factor+local": {"slope": False, "local": True, "clamp": False},
    "remap": {"slope": True, "local": False, "clamp": False},
    "remap+local": {"slope": True, "local": True, "clamp": False},
    "remap+local clamped": {"slope": True, "local": True, "clamp": True},  # the product's (shape.py defaults)
    "local only": {"slope": False, "local": True, "keep_others": True},
    "shape first": {},  # the product's method at the network's scale, before the hint's `_scale` step
}
HINTS_OF = {"shape first": ("known-distance",)}  # methods measured with some hints only


def one_factor(d: np.ndarray, z: np.ndarray) -> shape.Remap | None:
    """The one-factor variant (slope 1): the Cauchy-weighted mean of log(z / d), as shape.fit_remap's loop."""
    ok = np.isfinite(d) & np.isfinite(z) & (d > 0) & (z > 0)
    if int(ok.sum()) < shape.MIN_POINTS:
        return None
    x, y = np.log(d[ok]), np.log(z[ok])
    x0 = float(np.median(x))
    a = float(np.median(y - x)) + x0
    for _ in range(shape.IRLS_STEPS):
        res = y - (a + (x - x0))
        s = max(float(1.4826 * np.median(np.abs(res - np.median(res)))), shape.NOISE_FLOOR)
        w = 1.0 / (1.0 + (res / (2.385 * s)) ** 2)  # Cauchy weights
        a = float(np.sum(w * (y - (x - x0))) / np.sum(w))
    res = y - (a + (x - x0))
    s = float(1.4826 * np.median(np.abs(res - np.median(res))))
    lo, hi = np.percentile(x, [5, 95])
    return shape.Remap(a, 1.0, x0, int(ok.sum()), s, float(np.std(x)), float(lo), float(hi))


def correct_variant(prims, K, size, px, z, *, slope=True, local=True, clamp=True, keep_others=False):
    """shape.correct_view with the probe's variants: slope=False (one factor), local=False (no per-primitive
    blend), clamp=False (the remap extrapolated beyond the points' depths), keep_others=True (factor 1 for
    the primitives without points).  The defaults are the product's."""
    d, pid = shape.depth_at_points(prims, K, size, px)
    ok = (d > 0) & (z > 0) & np.isfinite(z)
    remap = shape.fit_remap(d[ok], z[ok]) if slope else one_factor(d[ok], z[ok])
    if remap is None:
        return prims, shape.not_applied(f"fewer than {shape.MIN_POINTS} matched points with a depth")
    if not clamp:
        remap = replace(remap, low=-np.inf, high=np.inf)
    zc = np.maximum(prims.centers[:, 2].double().cpu().numpy(), 1e-6)
    lf = np.zeros(len(zc)) if keep_others else remap.log_factor(zc)
    if local:
        lf = shape.blend_points(lf, pid[ok], np.log(z[ok] / d[ok]))
    return shape.corrected(prims, np.exp(lf), remap, pid[ok] if local else None)


def view_points(run, k: int):
    """Network pixels and triangulated depth (camera k) of pair 0's inliers in view k (0 or 1)."""
    geo = run.twoview[0]
    if geo.points_1 is None:
        return None
    R, t = geo.T_1_from_2[:3, :3], geo.T_1_from_2[:3, 3]
    X = geo.points_1 if k == 0 else (geo.points_1 - t) @ R
    px = np.c_[geo.pixels_1 if k == 0 else geo.pixels_2, np.ones(len(X))] @ run.geos[k].affine.T
    return px[:, :2], X[:, 2]


def apply_method(run, params) -> list[dict]:
    out = []
    for k in range(2):
        pts = view_points(run, k)
        if params is None or pts is None:
            out.append({"applied": False})
            continue
        T = run.T_1_from[k]
        prims = run.view_prims[k]
        local = prims.transformed(invert_pose(T).to(prims.centers), new_frame=k)
        local, summ = correct_variant(local, run.K_net[k], run.geos[k].network_size, *pts, **params)
        run.view_prims[k] = local.transformed(T.to(prims.centers), new_frame=0)
        out.append(summ)
    return out


def render_view1(run) -> np.ndarray:
    from plana3r_core.render import render_primitives

    prims = run.view_prims[0]
    H, W = run.images[0].shape[:2]
    r = render_primitives(prims.centers, prims.quats, prims.radii,
                          torch.from_numpy(run.k_uploaded(0)).to(prims.centers),
                          invert_pose(run.T_1_from[0]).to(prims.centers), H, W)  # fmt: skip
    return r.depth.float().cpu().numpy()


def oracle(pred: np.ndarray, gt: np.ndarray) -> float:
    ok = np.isfinite(gt) & (gt > 1e-3) & (gt <= 10) & (pred > 0)
    if ok.sum() < 10:
        return float("nan")
    b, a = np.polyfit(np.log(pred[ok]), np.log(gt[ok]), 1)
    out = np.where(pred > 0, np.exp(a + b * np.log(np.maximum(pred, 1e-9))), 0.0)
    return depth_metrics(out, gt).abs_rel


def probe_pair(blob: bytes, index: int, methods: dict = METHODS) -> dict:
    first = pickle.loads(blob)
    gt = first["gt"]
    pair = SimpleNamespace(T_1_from_2=gt["T_1_from_2"], depth=gt["depth"], K=gt["K"])
    row = {
        "pair": gt["name"],
        "pose_source": first["run"].twoview[0].pose_source,
        "points": 0 if first["run"].twoview[0].points_1 is None else len(first["run"].twoview[0].points_1),
    }
    gt0 = np.asarray(gt["depth"][0], np.float64) if gt["depth"][0] is not None else None
    if gt0 is None:
        return row
    for hint in HINTS:
        h = hint_from_gt(hint, pair, index)
        if hint != "none" and h is None:
            row[hint] = None
            continue
        for name, params in methods.items():
            if hint not in HINTS_OF.get(name, HINTS):
                continue
            run = pickle.loads(blob)["run"]
            run.options = run.options.model_copy(update={"scale": ScaleHint.model_validate(h) if h else None})
            with torch.inference_mode():
                if name == "shape first":  # equivalent for a baseline (scale-equivariant), not for a known
                    summ = apply_method(run, params)  # distance, whose points are located on the primitives
                    pipeline._scale(run)
                else:
                    pipeline._scale(run)
                    summ = apply_method(run, params)
                pred = render_view1(run)
            m = depth_metrics(pred, gt0)
            aligned = depth_metrics(pred, gt0, median_scale=True).abs_rel
            cell = {"abs_rel": m.abs_rel, "delta1": m.delta1, "aligned": aligned, "views": summ}
            if name == "today":
                cell["oracle"] = oracle(pred, gt0)
                cell["factor"] = run.scale.factor
            row.setdefault(hint, {})[name] = cell
    return row


def summarise(paths: str) -> None:
    """Tables from one or more probe outputs (comma-separated; rows of the same pair are merged)."""
    merged: dict = {}
    for path in paths.split(","):
        for r in map(json.loads, Path(path).read_text().splitlines()):
            m = merged.setdefault((r["set"], r["index"]), {})
            for k, v in r.items():
                if isinstance(v, dict) and isinstance(m.get(k), dict):
                    m[k] = m[k] | v
                else:
                    m[k] = v
    rows = list(merged.values())
    out = sys.stdout
    sets = sorted({r["set"] for r in rows})
    for s in sets:
        rs = [r for r in rows if r["set"] == s]
        out.write(f"\n{s} ({len(rs)} pairs)\n")
        out.write(
            "| hint | method | view-1 AbsRel | median-aligned | median over pairs | δ<1.25 | oracle |\n"
        )
        out.write("|---|---|---|---|---|---|---|\n")
        for hint in HINTS:
            for name in METHODS:
                cells = [r[hint][name] for r in rs if r.get(hint) and name in r[hint]]
                if not cells:
                    continue
                a = np.array([c["abs_rel"] for c in cells])
                al = np.array([c["aligned"] for c in cells])
                d1 = np.array([c["delta1"] for c in cells])
                orc = np.array([c.get("oracle", np.nan) for c in cells])
                o = f"{np.nanmean(orc):.3f}" if name == "today" else ""
                out.write(
                    f"| {hint} | {name} | {np.nanmean(a):.3f} | {np.nanmean(al):.3f} | "
                    f"{np.nanmedian(a):.3f} | {np.nanmean(d1):.3f} | {o} |\n"
                )


def eval_tables(paths: str) -> None:
    """docs/quality.md's tables from `plana3r eval --json` files (comma-separated): the summary's columns and
    the median over pairs of view 1's raw AbsRel (from the per-pair rows)."""
    f = lambda v, n=3: "—" if v is None or not np.isfinite(v) else f"{v:.{n}f}"  # noqa: E731
    out = sys.stdout
    for path in paths.split(","):
        doc = json.loads(Path(path).read_text())
        for st in doc.get("sets", [doc]):  # a .partial file holds one set
            out.write(
                f"\n**{st['name']}** ({st['pairs']} pairs)\n\n| method | rot. median (°) | transl. direction "
                "median (°) | metric transl. error median (m) | view-1 AbsRel | view-1 AbsRel median-aligned "
                "| view-1 AbsRel, median over pairs | view-1 δ<1.25 | no hint / scale warnings |\n"
            )
            out.write("|---|---|---|---|---|---|---|---|---|\n")
            for name, m in st["methods"].items():
                p, d, h = m.get("pose", {}), m.get("depth_view1", {}), m.get("scale_hint")
                per = [r[name]["abs_rel"][0] for r in st["per_pair"] if r.get(name, {}).get("abs_rel")]
                med = float(np.median(per)) if per else None
                hint = f"{h['missing']} / {h['warnings']}" if h else f"failures {m['failures']}"
                out.write(
                    f"| {name} | {f(p.get('rotation_median_deg'), 2)} | "
                    f"{f(p.get('translation_angle_median_deg'), 1)} | {f(p.get('translation_median_m'))} | "
                    f"{f(d.get('abs_rel'))} | {f(d.get('abs_rel_aligned'))} | {f(med)} | "
                    f"{f(d.get('delta1'))} | {hint} |\n"
                )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--summary", default=None)
    ap.add_argument("--eval-tables", default=None, help="plana3r eval --json files: docs/quality.md tables")
    ap.add_argument("--sets", default=None, help="comma-separated set names (default all)")
    ap.add_argument("--methods", default=None, help="comma-separated METHODS (default all)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.summary:
        summarise(args.summary)
        return
    if args.eval_tables:
        eval_tables(args.eval_tables)
        return
    done = set()
    out = Path(args.out)
    if out.exists():
        done = {(r["set"], r["index"]) for r in map(json.loads, out.read_text().splitlines())}
    wanted = set(args.sets.split(",")) if args.sets else None
    methods = {m: METHODS[m] for m in args.methods.split(",")} if args.methods else METHODS
    with out.open("a") as fh:
        for d in sorted(Path(args.cache).iterdir()):
            if wanted and d.name not in wanted:
                continue
            for f in sorted(d.glob("*.pkl")):
                i = int(f.stem)
                if (d.name, i) in done:
                    continue
                row = probe_pair(f.read_bytes(), i, methods) | {"set": d.name, "index": i}
                fh.write(json.dumps(row, default=float) + "\n")
                fh.flush()


if __name__ == "__main__":
    main()
