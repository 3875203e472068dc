"""Research probe (Run 11): SIFT image size and keypoint cap of `twoview.match` against pose quality and cost.

For the pairs of each real set (`--max-pairs` per set, the evaluation's sampling): `match_images` with each
(long side, keypoint cap) variant, then the pose from the matches with the true K
(`twoview.pose.estimate_pose`, auto mode: the pipeline's two-view pose step).  Prints per set and variant:
rotation error median (deg), translation direction error median (deg), pairs whose pose came from the
matches, matches median, and the process CPU ms of the matching (all OpenCV threads).  The variants run
back to back on each pair, so the load of a shared machine falls on all of them alike.

    OMP_NUM_THREADS=1 python scripts/research/match_size_probe.py --max-pairs 12 \
        ../shared/data/real/demon_tum_rgbd ../shared/data/real/hololens_dvmvs ...
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from plana3r_core.evaluation.pairs import resolve
from plana3r_core.twoview.match import match_images
from plana3r_core.twoview.pose import SOURCE_MATCHES, estimate_pose

VARIANTS = ((640, 4000), (640, 2000), (512, 4000), (480, 4000))


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _errors(p, m) -> tuple[float, float, bool]:
    """(rotation error, direction error, from the matches?) of the pose from matches m with the true K; a
    pair without a pose from the matches counts with the identity (rotation) and 90 deg (direction)."""
    T = np.asarray(p.T_1_from_2, np.float64)
    R_true, t_true = T[:3, :3].T, -T[:3, :3].T @ T[:3, 3]  # T_2_from_1
    rel = estimate_pose(m, p.K[0], p.K[1], "auto")
    if rel.source != SOURCE_MATCHES or rel.R is None:
        rot = math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(R_true) - 1) / 2))))
        return rot, 90.0, False
    rot = math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(rel.R @ R_true.T) - 1) / 2))))
    return rot, _angle(rel.t.ravel(), t_true), True


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sets", nargs="+")
    ap.add_argument("--max-pairs", type=int, default=30)
    args = ap.parse_args()
    for root in args.sets:
        for s in resolve(root, max_pairs=args.max_pairs):
            rows = {v: {"rot": [], "dir": [], "ok": 0, "n": [], "cpu": []} for v in VARIANTS}
            for p in s:
                for v in VARIANTS:
                    c0 = time.process_time()
                    m = match_images(p.images[0], p.images[1], long_side=v[0], max_keypoints=v[1])
                    rows[v]["cpu"].append((time.process_time() - c0) * 1e3)
                    rot, dirn, ok = _errors(p, m)
                    rows[v]["rot"].append(rot)
                    rows[v]["dir"].append(dirn)
                    rows[v]["ok"] += ok
                    rows[v]["n"].append(len(m))
            _say(f"== {s.name}: {len(rows[VARIANTS[0]]['rot'])} pairs")
            _say("| long side | keypoints | rotation median deg | direction median deg | pose from matches | "
                 "matches median | match CPU ms median |")  # fmt: skip
            _say("|---|---|---:|---:|---:|---:|---:|")
            for v, r in rows.items():
                med = {k: float(np.median(r[k])) for k in ("rot", "dir", "n", "cpu")}
                _say(f"| {v[0]} | {v[1]} | {med['rot']:.3f} | {med['dir']:.2f} | {r['ok']}/{len(r['rot'])} | "
                     f"{med['n']:.0f} | {med['cpu']:.0f} |")  # fmt: skip


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
