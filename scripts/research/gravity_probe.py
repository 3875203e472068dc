"""Gravity from the lines: which estimator variant and which checks measure best on the real sets.

    python scripts/research/gravity_probe.py cache --data ../shared/data/real/demon_tum_rgbd --out /tmp/g.pkl
    python scripts/research/gravity_probe.py score /tmp/g.pkl [/tmp/h.pkl ...]
    python scripts/research/gravity_probe.py cost --pair ../shared/data/real/demon_tum_rgbd/pair_00001

`cache` runs the product pipeline (tiny, default options) once per pair and keeps what the gravity step saw
(`Gravity.extras["inputs"]`: every view's LSD segments, T_1_from_k's rotations, the floor in the matches,
the network's primitives), view 1's true floor normal (evaluation.gt_planes) and the true relative
rotation; `score` re-runs `room.gravity.estimate_gravity` with each variant on those inputs (seconds) and
prints median / p90 / within 2° / within 5° per set.  Also: the VPs matched across views as a check of the
relative rotation (`rotation` rows: the pipeline's rotation error before / after aligning view 2's own
vertical and axes to view 1's).  `cost`: the tiny pipeline's time per pair with the gravity step on / off.
"""

from __future__ import annotations

import argparse
import logging
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def _deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def cache(args) -> None:
    import torch

    from plana3r_core.evaluation.gt_planes import true_floor_normal
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    torch.set_num_threads(1)
    model = load_model("tiny")
    out = []
    for spec in args.data:
        for s in resolve(spec, max_pairs=args.max_pairs):
            for p in s:
                if p.depth[0] is None:
                    continue
                truth = true_floor_normal(p.depth[0], p.K[0])
                if truth is None:
                    continue
                t0 = time.perf_counter()
                with torch.inference_mode():
                    r = reconstruct(p.images, p.K, model, ReconstructOptions())
                g = r.gravity
                out.append({"set": s.name, "name": p.name, "inputs": g.extras["inputs"], "truth": truth,
                            "R_gt": p.T_1_from_2[:3, :3], "R_pred": r.views[1].T_1_from_k[:3, :3],
                            "up": g.up, "source": g.source, "ms": r.timings_ms.get("gravity"),
                            "total_s": time.perf_counter() - t0})  # fmt: skip
                logging.info("%s %s %.1f deg %s", s.name, p.name, _deg(g.up, truth), g.source)
    with open(args.out, "wb") as f:
        pickle.dump(out, f)


def _rot_deg(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit a onto unit b."""
    v, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def _frame_rotation(g1, g2, R_pred: np.ndarray) -> np.ndarray | None:
    """R_1_from_2 from the two views' own Manhattan frames (up + first axis), the sign / quarter-turn of the
    horizontal axis closest to the pipeline's rotation; None without an axis in both views."""
    if not len(g1.axes) or not len(g2.axes):
        return None
    F1 = np.stack([g1.axes[0], np.cross(g1.up, g1.axes[0]), g1.up], 1)
    best = None
    for k in range(4):
        a = g2.axes[0]
        for _ in range(k):
            a = np.cross(g2.up, a)
        F2 = np.stack([a, np.cross(g2.up, a), g2.up], 1)
        R = F1 @ F2.T
        if best is None or _rot_deg(R.T @ R_pred) < _rot_deg(best.T @ R_pred):
            best = R
    return best


def _table(title: str, res: dict[str, list[float]]) -> None:
    out = [f"\n## {title}\n", "| variant | median | p90 | within 2° | within 5° |", "|---|---|---|---|---|"]
    for name, v in res.items():
        v = np.asarray([x for x in v if x is not None], float)
        if v.size:
            out.append(f"| {name} | {np.median(v):.2f} | {np.percentile(v, 90):.1f} | {np.mean(v <= 2):.0%} "
                       f"| {np.mean(v <= 5):.0%} |")  # fmt: skip
    sys.stdout.write("\n".join(out) + "\n")


VARIANTS = {
    "product": {},
    "support only": {"w_triple": 0, "w_floor": 0},
    "+ network": {"w_network": 1},
    "+ views": {"w_views": 1},
    "no floor check": {"w_floor": 0},
    "no triple": {"w_triple": 0},
    "triple x3": {"w_triple": 3},
}


def score(args) -> None:
    from plana3r_core.room import gravity as G

    rows = []
    for path in args.caches:
        with open(path, "rb") as f:
            rows += pickle.load(f)
    for s in sorted({r["set"] for r in rows}) + ["all"]:
        rs = [r for r in rows if s in ("all", r["set"])]
        res = {"camera upright": [_deg(G.CAMERA_UP, r["truth"]) for r in rs]}
        for name, w in VARIANTS.items():
            res[name] = [_deg(G.estimate_gravity(r["inputs"], **w).up, r["truth"]) for r in rs]
        one = [replace(r["inputs"], segments=r["inputs"].segments[:1], R_1_from=[np.eye(3)]) for r in rs]
        res["view 1 only"] = [
            _deg(G.estimate_gravity(i).up, r["truth"]) for i, r in zip(one, rs, strict=True)
        ]
        true_r = [replace(r["inputs"], R_1_from=[np.eye(3), r["R_gt"]]) for r in rs]
        res["true rotation"] = [
            _deg(G.estimate_gravity(i).up, r["truth"]) for i, r in zip(true_r, rs, strict=True)
        ]
        _table(f"{s}: angle to the true floor normal ({len(rs)} pairs)", res)
        rot = {"pipeline": [], "pipeline, tilt from the VPs": [], "Manhattan frames of the two views": [],
               "pipeline where the up vectors agree within 2°": []}  # fmt: skip
        for r in rs:
            if len(r["inputs"].segments) < 2:
                continue
            i = r["inputs"]
            g1 = G.estimate_gravity(replace(i, segments=i.segments[:1], R_1_from=[np.eye(3)]))
            g2 = G.estimate_gravity(
                replace(i, segments=i.segments[1:], R_1_from=[np.eye(3)], floor_normal=None)
            )
            R = r["R_pred"]
            rot["pipeline"].append(_rot_deg(R.T @ r["R_gt"]))
            if g1.source == "lines" and g2.source == "lines":
                A = _align(R @ g2.up, g1.up)
                rot["pipeline, tilt from the VPs"].append(_rot_deg((A @ R).T @ r["R_gt"]))
                F = _frame_rotation(g1, g2, R)
                rot["Manhattan frames of the two views"].append(
                    None if F is None else _rot_deg(F.T @ r["R_gt"])
                )
                if _deg(R @ g2.up, g1.up) <= 2:
                    rot["pipeline where the up vectors agree within 2°"].append(_rot_deg(R.T @ r["R_gt"]))
            else:
                rot["pipeline, tilt from the VPs"].append(_rot_deg(R.T @ r["R_gt"]))
        _table(f"{s}: relative rotation error (°)", rot)


def cost(args) -> None:
    """The full tiny pipeline on one 640x480 pair with the gravity step on and off, alternating in one
    process (medians of `--repeats` runs each), and the gravity step's own time."""
    import torch

    from bench.machine import header_line
    from plana3r_core.inputs.photo import load_image
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    torch.set_num_threads(1)
    files = sorted(p for p in (args.pair / "rgb").iterdir() if p.suffix in (".png", ".jpg"))[:2]
    images, K = [load_image(f) for f in files], np.loadtxt(args.pair / "intrinsics.txt")
    model = load_model("tiny")
    runs: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    for i in range(2 * args.repeats + 2):
        on = bool(i % 2)
        t0 = time.perf_counter()
        with torch.inference_mode():
            r = reconstruct(images, [K, K], model, ReconstructOptions(gravity=on))
        if i >= 2:  # the first of each: warm-up
            runs[on].append((time.perf_counter() - t0, r.timings_ms.get("gravity", 0.0)))
    sys.stdout.write(f"{header_line()}\npair {args.pair} ({images[0].shape[1]}x{images[0].shape[0]}), "
                     f"{args.repeats} runs each, alternating\n\n| gravity step | pipeline s/pair (median) | "
                     "gravity ms (median) |\n|---|---|---|\n")  # fmt: skip
    for on in (False, True):
        t = np.array(runs[on])
        sys.stdout.write(
            f"| {'on' if on else 'off'} | {np.median(t[:, 0]):.3f} | {np.median(t[:, 1]):.0f} |\n"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("cache")
    c.add_argument("--data", action="append", required=True)
    c.add_argument("--max-pairs", type=int, default=80)
    c.add_argument("--out", required=True)
    s = sub.add_parser("score")
    s.add_argument("caches", nargs="+")
    c2 = sub.add_parser("cost")
    c2.add_argument("--pair", type=Path, required=True)
    c2.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    {"cache": cache, "score": score, "cost": cost}[args.cmd](args)


if __name__ == "__main__":
    main()
