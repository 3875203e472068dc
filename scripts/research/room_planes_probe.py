"""Snapping angles, relative merge thresholds and the floor along gravity, measured on the real sets without
running the network once per variant (docs/runs/2026-12-25-room-planes.md).

    nice -n 10 python scripts/research/room_planes_probe.py cache --out /tmp/rp/cache
    nice -n 10 python scripts/research/room_planes_probe.py variants --cache /tmp/rp/cache --gravity product

`cache`: every pair of the sets of `plana3r eval` (`split:../shared/data/real`: DeMoN 80, HoloLens frames
>= 100 40, TUM fr1 2; `../shared/data/real/tum_fr3_long_office --max-pairs 30`) through the product pipeline
(defaults: snapping off), one pickle per pair: the reconstruction's primitives (camera 1, before snapping),
the views' K / pose / size, its gravity, the floor cue from the photos, the true depth of view 1 with its
floor (`evaluation.floor.gt_floor`) and planes (`gt_planes`).

`variants`: per cached pair and variant, the primitives snapped (or not) with the chosen gravity (`product`:
the pipeline's; `truth`: the true floor normal of view 1, pairs without a true floor get none), each view's
depth re-rendered from its own primitives exactly as the pipeline's `_render`, the plane stage
(`planes.stage.build_planes`: merge, kinds, segmentation), then the room rows (`evaluation.room`) and view 1's
raw and median-scaled AbsRel.  Also the floor prior's scale factor with the floor found along gravity and
along the camera's axis (`twoview.floor`, the fusion's rule), applied to the depth as the fusion would.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import pickle
import time
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("room_planes_probe")
SPECS = (("split:/work/shared/data/real", 40), ("/work/shared/data/real/tum_fr3_long_office", 30))


def gt_planes(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    from plana3r_core.evaluation.room import gt_plane_labels

    return gt_plane_labels(depth, K)


def cache(args) -> None:
    from plana3r_core.evaluation.floor import gt_floor
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    model = load_model("tiny")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for spec, n in SPECS:
        for s in resolve(spec, None, n, 0):
            for i, p in enumerate(s):
                if args.limit and i >= args.limit:
                    break
                path = out / f"{s.name}__{p.name.replace(':', '_').replace('/', '_')}.pkl"
                if path.exists() or p.depth[0] is None:
                    continue
                t0 = time.perf_counter()
                with torch.inference_mode():
                    recon = reconstruct(p.images, p.K, model, ReconstructOptions(model="tiny"))
                views = [{"K": v.K, "T": v.T_1_from_k, "H": v.height, "W": v.width} for v in recon.views]
                doc = {
                    "set": s.name,
                    "pair": p.name,
                    "primitives": recon.primitives,
                    "views": views,
                    "image0": p.images[0],
                    "gravity": recon.gravity,
                    "floor": recon.floor,
                    "gt_depth": p.depth[0],
                    "gt_K": p.K[0],
                    "gt_T": p.T_1_from_2,
                    "gt_floor": gt_floor(p.depth[0], p.K[0]),
                    "gt_planes": gt_planes(p.depth[0], p.K[0]),
                    "baseline_m": float(np.linalg.norm(recon.views[1].T_1_from_k[:3, 3])),
                    "points_1": None,
                }
                path.write_bytes(pickle.dumps(doc))
                log.info("%s %s %.1f s", s.name, p.name, time.perf_counter() - t0)


def add_gravity(args) -> None:
    """The pipeline's gravity step (`pipeline._gravity`: room.lines + room.gravity) on each cached pair, for
    caches written before that step existed: both photos' segments through their K, the views' rotations,
    the cached floor cue and primitives."""
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.room.gravity import GravityInputs, estimate_gravity
    from plana3r_core.room.lines import detect_segments

    docs = {}
    for path in sorted(Path(args.cache).glob("*.pkl")):
        doc = pickle.loads(path.read_bytes())
        if args.force or doc.get("gravity") is None:
            docs[(doc["set"], doc["pair"])] = (path, doc)
    for spec, n in SPECS:
        for s in resolve(spec, None, n, 0):
            for p in s:
                if (s.name, p.name) not in docs:
                    continue
                path, doc = docs[(s.name, p.name)]
                Ks = [v["K"] for v in doc["views"]]
                segments = [detect_segments(im, K) for im, K in zip(p.images, Ks, strict=True)]
                prims, fl = doc["primitives"], doc["floor"]
                inputs = GravityInputs(
                    segments,
                    [np.asarray(v["T"])[:3, :3] for v in doc["views"]],
                    floor_normal=None if fl is None else np.asarray(fl.normal, np.float64),
                    floor_height_m=None if fl is None else float(fl.height_m),
                    network_normals=prims.normals.double().numpy(),
                    network_areas=(4 * prims.radii[:, 0] * prims.radii[:, 1]).double().numpy(),
                )
                doc["gravity"] = estimate_gravity(inputs)
                path.write_bytes(pickle.dumps(doc))
                log.info("%s %s gravity %s", s.name, p.name, doc["gravity"].source)


def _recon(doc, prims, gravity):
    from plana3r_core.reconstruction import Reconstruction, ViewResult
    from plana3r_core.render import render_primitives

    views = []  # view 1 only: every metric is of view 1 (the merge sees every view's primitives)
    for k, v in enumerate(doc["views"][:1]):
        own = prims.select(prims.view == k)
        T_cam_from_1 = torch.from_numpy(np.linalg.inv(v["T"])).to(own.centers)
        r = render_primitives(
            own.centers,
            own.quats,
            own.radii,
            torch.from_numpy(v["K"]).to(own.centers),
            T_cam_from_1,
            v["H"],
            v["W"],
        )
        z = np.zeros((v["H"], v["W"]), np.float32)
        views.append(
            ViewResult(
                index=k,
                width=v["W"],
                height=v["H"],
                K=v["K"],
                T_1_from_k=v["T"],
                image=doc["image0"] if k == 0 else np.zeros((v["H"], v["W"], 3), np.uint8),
                depth=r.depth.float().cpu().numpy(),
                normal=np.zeros((v["H"], v["W"], 3)),
                alpha=z,
            )
        )
    rec = Reconstruction(model="tiny", views=views, primitives=prims, floor=copy.deepcopy(doc["floor"]))
    rec.gravity = copy.deepcopy(gravity)
    return rec


def _gravity(doc, which: str):
    from plana3r_core.room.frame import Gravity

    if which == "product":
        return doc["gravity"]
    gt = doc["gt_floor"]
    if gt is None:
        return None
    return Gravity(up=np.asarray(gt.normal, np.float64), source="floor", confidence=1.0, reason="truth")


VARIANTS = {
    "snap off": (None, 0.0, 0.0),
    "snap 10": (10.0, 0.0, 0.0),
    "snap 15": (15.0, 0.0, 0.0),
    "snap 20": (20.0, 0.0, 0.0),
    "snap 25": (25.0, 0.0, 0.0),
    "snap 30": (30.0, 0.0, 0.0),
    "rel 0.05/0.025": (None, 0.05, 0.025),
    "rel 0.1/0.05": (None, 0.1, 0.05),
    "snap 20 + rel 0.05/0.025": (20.0, 0.05, 0.025),
    "snap 20 + rel 0.1/0.05": (20.0, 0.1, 0.05),
    "snap 30 + rel 0.1/0.05": (30.0, 0.1, 0.05),
}


def _scale_rows(doc, rec, pred: np.ndarray, snapped: bool) -> dict:
    """The floor prior's fusion (twoview.floor.fuse_scale, its rule) with each floor detector: the photos'
    cue along the camera axis (the pipeline's today), the planes detector along the camera axis, and the
    floor of the room stage (kinds: the lowest large horizontal plane along gravity).  Per detector: found,
    real, the scale ratio (view 1, median predicted / true depth) after the fusion's factor, view-1 AbsRel."""
    from plana3r_core.metrics import depth_metrics
    from plana3r_core.twoview.floor import FloorCue, floor_from_planes, fuse_scale

    gt = doc["gt_floor"]
    gd = doc["gt_depth"]
    ok = (gd > 1e-3) & (gd <= 10) & (pred > 0)
    ratio = float(np.median(pred[ok] / gd[ok])) if ok.any() else float("nan")
    labels = rec.views[0].labels
    out = {}
    cues = {}
    if not snapped:
        cues["photos, camera axis"] = doc["floor"]
        cues["planes, camera axis"] = floor_from_planes(rec.planes)
    fl = next((p for p in rec.planes if p.kind == "floor"), None)
    if fl is not None and rec.gravity is not None and rec.gravity.floor_height_m:
        cues["room floor, gravity"] = FloorCue(
            np.asarray(fl.normal),
            float(rec.gravity.floor_height_m),
            "planes",
            len(fl.members),
            1.0,
            0.0,
            0.0,
            1.0,
            plane_id=fl.id,
        )
    else:
        cues["room floor, gravity"] = None
    for name, cue in cues.items():
        real = False
        if cue is not None and gt is not None:
            if cue.source == "photos" and cue.pixels is not None and len(cue.pixels):
                u = np.clip(np.rint(cue.pixels[:, 0]).astype(int), 0, gt.mask.shape[1] - 1)
                v = np.clip(np.rint(cue.pixels[:, 1]).astype(int), 0, gt.mask.shape[0] - 1)
                real = bool(gt.mask[v, u].mean() >= 0.5)
            elif cue.plane_id is not None and labels is not None:
                on = labels == cue.plane_id
                real = bool(on.any() and gt.mask[on].mean() >= 0.5)
        f = fuse_scale(cue).factor
        out[name] = {
            "found": cue is not None,
            "real": real,
            "fused": f != 1.0,
            "ratio": ratio * f,
            "abs_rel": depth_metrics(pred * f, gd).abs_rel,
            "ratio_before": ratio,
        }
    return out


def variants(args) -> None:
    from plana3r_core.evaluation.room import floor_numbers, plane_numbers, summarise
    from plana3r_core.metrics import depth_metrics
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.planes.stage import build_planes
    from plana3r_core.room.snap import snap_primitives

    names = args.variants.split(",") if args.variants else list(VARIANTS)
    rows: dict = {}
    for path in sorted(Path(args.cache).glob("*.pkl")):
        doc = pickle.loads(path.read_bytes())
        g = _gravity(doc, args.gravity)
        for name in names:
            angle, rel, fine_rel = VARIANTS[name]
            opts = ReconstructOptions(model="tiny")
            opts.merge.distance_rel, opts.merge.fine_distance_rel = rel, fine_rel
            prims = doc["primitives"]
            if angle is not None:
                prims, _ = snap_primitives(prims, g, angle)
            rec = build_planes(_recon(doc, prims, g), opts)
            gt_d = doc["gt_depth"]
            pred = rec.views[0].depth
            v0 = rec.views[0]
            planes_depth = np.where(v0.labels > 0, v0.plane_depth, pred)
            row = {
                "abs_rel": depth_metrics(pred, gt_d).abs_rel,
                "abs_rel_planes": depth_metrics(planes_depth, gt_d).abs_rel,
                "abs_rel_planes_aligned": depth_metrics(planes_depth, gt_d, median_scale=True).abs_rel,
                "scale": _scale_rows(doc, rec, pred, angle is not None),
                "abs_rel_aligned": depth_metrics(pred, gt_d, median_scale=True).abs_rel,
                "floor": floor_numbers(rec, doc["gt_floor"]),
                "planes": plane_numbers(rec, doc["gt_planes"], gt_d),
            }
            rows.setdefault(doc["set"], {}).setdefault(name, []).append(row)
        log.info("%s", path.name)
    out = {}
    for s, by in rows.items():
        out[s] = {}
        for name, rs in by.items():
            sm = summarise(rs)
            sm["abs_rel"] = float(np.nanmean([r["abs_rel"] for r in rs]))
            for key in ("abs_rel_aligned", "abs_rel_planes", "abs_rel_planes_aligned"):
                sm[key] = float(np.nanmean([r[key] for r in rs]))
            sm["scale"] = {}
            for det in rs[0]["scale"]:
                xs = [r["scale"][det] for r in rs]
                rat = np.array([x["ratio"] for x in xs])
                sm["scale"][det] = {
                    "found": sum(x["found"] for x in xs),
                    "real": sum(x["real"] for x in xs),
                    "fused": sum(x["fused"] for x in xs),
                    "within_15": float(np.mean(np.abs(rat - 1) <= 0.15)),
                    "within_15_before": float(
                        np.mean(np.abs(np.array([x["ratio_before"] for x in xs]) - 1) <= 0.15)
                    ),
                    "abs_rel": float(np.nanmean([x["abs_rel"] for x in xs])),
                }
            out[s][name] = sm
    if args.json:
        Path(args.json).write_text(
            json.dumps({"gravity": args.gravity, "sets": out, "rows": rows}, default=float, indent=1)
        )
    _print(out)


def _print(out: dict) -> None:
    import sys

    cols = [
        "variant",
        "AbsRel",
        "AbsRel scaled",
        "AbsRel planes",
        "planes scaled",
        "RI",
        "VOI",
        "SC",
        "recall@0.1/0.3/0.6",
        "scaled",
        "floor found/real/GT",
        "floor inst.",
        "floor normal (°)",
        "gravity (°)",
    ]
    lines = []
    for s, by in out.items():
        lines += [f"\n**{s}**\n", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for name, m in by.items():
            pr = m.get("plane_recall", [float("nan")] * 13)
            ps = m.get("plane_recall_scaled", [float("nan")] * 13)
            keys = (
                "abs_rel",
                "abs_rel_aligned",
                "abs_rel_planes",
                "abs_rel_planes_aligned",
                "RI",
                "VOI",
                "SC",
            )
            cells = [
                name,
                *(f"{m[k]:.3f}" for k in keys),
                "/".join(f"{pr[i]:.2f}" for i in (2, 6, 12)),
                "/".join(f"{ps[i]:.2f}" for i in (2, 6, 12)),
                f"{m['floor_found']}/{m['floor_real']}/{m['gt_floor']}",
                f"{m['instances']:.1f}",
                f"{m['normal_deg']:.1f}",
                f"{m['gravity_deg']:.1f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            "| variant | floor detector | found | real | fused | scale within 15 % (before) | AbsRel |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, m in by.items():
            for det, x in m["scale"].items():
                lines.append(
                    f"| {name} | {det} | {x['found']} | {x['real']} | {x['fused']} | "
                    f"{x['within_15']:.2f} ({x['within_15_before']:.2f}) | {x['abs_rel']:.3f} |"
                )
    sys.stdout.write("\n".join(lines) + "\n")


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("cache")
    c.add_argument("--out", required=True)
    c.add_argument("--limit", type=int, default=0, help="pairs per set (0: all)")
    gr = sub.add_parser("gravity")
    gr.add_argument("--cache", required=True)
    gr.add_argument("--force", action="store_true")
    v = sub.add_parser("variants")
    v.add_argument("--cache", required=True)
    v.add_argument("--gravity", default="product", choices=["product", "truth"])
    v.add_argument("--variants", default=None, help="comma-separated names of VARIANTS (default: all)")
    v.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    {"cache": cache, "gravity": add_gravity, "variants": variants}[args.cmd](args)


if __name__ == "__main__":
    main()
