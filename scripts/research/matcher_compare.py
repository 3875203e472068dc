"""OpenCV SIFT matching (the product's `twoview/match.py`) against pycolmap's own SIFT extraction and
matching, and pycolmap's guided matching, on the real sets: the relative pose from each set of matches
through the product's `twoview.pose.estimate_pose` ("matches" mode), and the time per pair.

    nice -n 10 python scripts/research/matcher_compare.py --data split:../shared/data/real \
        --data ../shared/data/real/tum_fr3_long_office --max-pairs 30 --every 2

pycolmap: the same grey image downscaled to `match.MATCH_LONG_SIDE` (INTER_AREA), SIFT on the CPU with one
thread, at most `match.MAX_KEYPOINTS` features, COLMAP's defaults otherwise (first octave -1, peak threshold
1/150, L1-root descriptors); brute-force matching with ratio 0.8, distance 0.7 and cross check (COLMAP's
defaults). Guided: COLMAP's calibrated two-view geometry of those matches, then `match_guided` (max error
`pose.MAX_ERROR_PX` pixels) adds the matches that agree with it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _colmap_features(img: np.ndarray, extractor):
    import cv2
    import pycolmap

    from plana3r_core.twoview.match import MATCH_LONG_SIDE

    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    s = min(1.0, MATCH_LONG_SIDE / max(g.shape))
    if s < 1:
        g = cv2.resize(g, (round(g.shape[1] * s), round(g.shape[0] * s)), interpolation=cv2.INTER_AREA)
    kp, desc = extractor.extract(pycolmap.Bitmap.from_array(np.ascontiguousarray(g)))
    xy = np.array([[k.x, k.y] for k in kp], np.float64).reshape(-1, 2)
    # COLMAP's keypoints: pixel corner at 0 -> centres at integers, back to the uploaded grid
    sx, sy = img.shape[1] / g.shape[1], img.shape[0] / g.shape[0]
    up = np.c_[xy[:, 0] * sx - 0.5, xy[:, 1] * sy - 0.5]
    return kp, desc, up, (sx, sy), xy


def _raw_camera(K: np.ndarray, scale: tuple[float, float]):
    """The camera of COLMAP's own keypoint grid (downscaled, pixel corner at 0) for an uploaded-pixel K."""
    from plana3r_core.twoview.pose import colmap_camera

    sx, sy = scale
    fx, fy, cx, cy = K[0, 0] / sx, K[1, 1] / sy, (K[0, 2] + 0.5) / sx, (K[1, 2] + 0.5) / sy
    return colmap_camera(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--max-pairs", type=int, default=30)
    ap.add_argument("--every", type=int, default=1, help="every n-th pair of each set")
    args = ap.parse_args()

    import pycolmap

    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.metrics import relative_pose_error
    from plana3r_core.twoview import pose as P
    from plana3r_core.twoview.match import MAX_KEYPOINTS, Matches, match_images
    from plana3r_core.twoview.stage import _pose

    eo = pycolmap.FeatureExtractionOptions()
    eo.num_threads = 1
    eo.sift.max_num_features = MAX_KEYPOINTS
    extractor = pycolmap.FeatureExtractor.create(eo, pycolmap.Device.cpu)
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = 1
    matcher = pycolmap.FeatureMatcher.create(mo, pycolmap.Device.cpu)

    def err(m: Matches, K, T):
        r = P.estimate_pose(m, *K, "matches")
        if r.R is None:
            return None
        e = relative_pose_error(_pose(r.R, r.t), T)
        return e.rotation_deg, e.translation_angle_deg

    lines = [
        "| set | matcher | pairs with a pose | rot. median (°) | dir. median (°) | rot. mean (°) "
        "| dir. mean (°) | matches (median) | s/pair (match) |",
        "|---" * 9 + "|",
    ]
    for spec in args.data:
        for s in resolve(spec, None, args.max_pairs, 0):
            acc: dict[str, list] = {
                "OpenCV SIFT (product)": [],
                "pycolmap SIFT": [],
                "pycolmap SIFT + guided": [],
            }
            for i, p in enumerate(s):
                if i % args.every:
                    continue
                K, T = p.K, p.T_1_from_2
                t0 = time.perf_counter()
                m = match_images(*p.images)
                acc["OpenCV SIFT (product)"].append((err(m, K, T), len(m), time.perf_counter() - t0))
                t0 = time.perf_counter()
                k1, d1, u1, s1, r1 = _colmap_features(p.images[0], extractor)
                k2, d2, u2, s2, r2 = _colmap_features(p.images[1], extractor)
                idx = matcher.match(k1, d1, k2, d2) if len(u1) and len(u2) else np.zeros((0, 2), np.uint32)
                idx = np.asarray(idx, np.int64).reshape(-1, 2)
                mc = Matches(u1[idx[:, 0]], u2[idx[:, 1]], (len(u1), len(u2)))
                dt = time.perf_counter() - t0
                acc["pycolmap SIFT"].append((err(mc, K, T), len(mc), dt))
                t0 = time.perf_counter()
                mg = mc
                if len(mc) >= P.MIN_MATCHES:
                    # match_guided works in COLMAP's own keypoint grid (downscaled, corner at 0): its cameras
                    c1, c2 = _raw_camera(K[0], s1), _raw_camera(K[1], s2)
                    geo = P.two_view_geometry(c1, r1[idx[:, 0]], c2, r2[idx[:, 1]])
                    geo.inlier_matches = idx[
                        np.asarray(geo.inlier_matches, np.int64).reshape(-1, 2)[:, 0]
                    ].astype(np.uint32)
                    if P._config_name(geo.config) not in ("DEGENERATE", "UNDEFINED"):
                        matcher.match_guided(P.MAX_ERROR_PX, k1, d1, c1, k2, d2, c2, geo)
                        gi = np.asarray(geo.inlier_matches, np.int64).reshape(-1, 2)
                        if len(gi) >= len(idx) // 2:
                            mg = Matches(u1[gi[:, 0]], u2[gi[:, 1]], (len(u1), len(u2)))
                acc["pycolmap SIFT + guided"].append((err(mg, K, T), len(mg), dt + time.perf_counter() - t0))
            for name, rows in acc.items():
                e = np.array([r[0] for r in rows if r[0] is not None]).reshape(-1, 2)
                lines.append(
                    f"| {s.name} | {name} | {len(e)} of {len(rows)} | {np.median(e[:, 0]):.2f} | "
                    f"{np.median(e[:, 1]):.1f} | {e[:, 0].mean():.2f} | {e[:, 1].mean():.1f} | "
                    f"{int(np.median([r[1] for r in rows]))} | {np.median([r[2] for r in rows]):.2f} |"
                )
                sys.stderr.write(lines[-1] + "\n")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
