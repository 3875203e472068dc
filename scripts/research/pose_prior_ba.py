"""Research probe: device poses as they are vs pycolmap's pose-prior bundle adjustment of the two views.

Question (issue 27, the poses hint): a phone (ARKit / ARCore) or a robot hands over its own camera poses;
they are not exact.  Does COLMAP's pose-prior bundle adjustment of the pair, with the project's matches and
the device positions as priors, give a relative pose closer to the truth than the device poses as given?

Noise model (the device's relative pose T_1_from_2 of a pair; one draw per pair, fixed seed):

* camera 2's centre, in camera 1's frame, moves by an isotropic Gaussian vector whose RMS length is
  `s` x the true baseline (visual-inertial odometry drifts in proportion to the distance travelled);
* the rotation is multiplied by exp([w]) with w an isotropic Gaussian rotation vector of RMS angle `r`.

Levels `LEVELS`: exact (0, 0); typical (2 %, 0.5 deg); poor (5 %, 2 deg).  The unit draws are the same at
every level (only their size changes), so the levels are comparable pair by pair.  Figures behind the
levels: docs/quality.md, "Run 10, 2026-12-22: device poses and pose-prior bundle adjustment".

Per pair and level:

(a) `device`: the perturbed pose as it is;
(b) `prior BA`: SIFT matches (`twoview.match.match_images`) -> the product's essential-matrix inliers
    (`twoview.pose.estimate_pose`, mode "matches": it does not look at the device pose) -> the inliers
    triangulated through the device pose (in front of both cameras, ray angle >= `MIN_POINT_ANGLE_DEG`)
    -> `pycolmap.create_pose_prior_bundle_adjuster`: PINHOLE cameras with the true K (fixed), both views'
    poses and the points free, soft-L1 reprojection loss of 1 px, one `PosePrior` per view at the device's
    camera centre (CARTESIAN), covariance (s x device baseline)^2 / 3 per axis (at least (1 mm)^2).  A pair
    without a matched pose, with fewer than `MIN_POINTS` points, or whose adjustment diverged (mean
    reprojection error above `MAX_REPROJ_PX`) keeps the device pose (counted).

    COLMAP's adjuster first aligns the reconstruction to the prior positions with a robust Sim3, and when that
    fails it drops every prior and fixes a three-point gauge, silently for fewer than three priors.  Its
    Sim3 estimator refuses collinear and coplanar centres, so two views (and three) never keep their priors
    (`--as-is` runs it so: pure reprojection, the scale free).  Here two extra images without observations
    (`anchors`: centres off the baseline, each with its exact prior) make the four centres non-coplanar:
    the alignment passes (an identity), and the priors of the two real views enter the problem (checked:
    the residual count includes them); the anchors themselves add no residual.

Errors against the GT relative pose (`metrics.pose.relative_pose_error`): rotation (deg), translation
direction (deg), metric translation ||t - t_gt|| (m); the table gives medians and means per set.

    OMP_NUM_THREADS=1 nice -n 10 python scripts/research/pose_prior_ba.py ../shared/data/real [--as-is]

Sets: demon_tum_rgbd (80 pairs), the evaluation split's hololens_dvmvs (40) and tum_fr1 pairs, and
tum_fr3_long_office (30 pairs, as `plana3r eval --max-pairs 30`).  No network is run.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from plana3r_core.evaluation.pairs import resolve
from plana3r_core.metrics.pose import relative_pose_error
from plana3r_core.twoview.bundle import adjustment_options
from plana3r_core.twoview.match import match_images
from plana3r_core.twoview.pose import SOURCE_MATCHES, bearings, estimate_pose
from plana3r_core.twoview.scale import MIN_POINT_ANGLE_DEG, triangulate

SEED = 2712
LEVELS = {"exact": (0.0, 0.0), "typical": (0.02, 0.5), "poor": (0.05, 2.0)}  # (s, r deg)
MIN_POINTS = 15
MIN_SIGMA_M = 1e-3
LOSS_PX = 1.0
MAX_REPROJ_PX = (
    4.0  # mean reprojection error after the adjustment above this: diverged (as twoview/bundle.py)
)


def rodrigues(w: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(w))
    if a < 1e-15:
        return np.eye(3)
    k = w / a
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


def device_pose(T_gt: np.ndarray, s: float, r_deg: float, u_t: np.ndarray, u_r: np.ndarray) -> np.ndarray:
    """The GT T_1_from_2 with camera 2's centre moved by s |t| u_t and its rotation by exp(r u_r)
    (u_t, u_r: isotropic unit-RMS Gaussian draws)."""
    T = np.array(T_gt, np.float64)
    base = float(np.linalg.norm(T[:3, 3]))
    T[:3, :3] = rodrigues(np.radians(r_deg) * u_r) @ T[:3, :3]
    T[:3, 3] = T_gt[:3, 3] + s * base * u_t  # camera 2's centre in camera 1 = t of T_1_from_2
    return T


def prior_ba(p1, p2, K1, K2, sizes, T_dev: np.ndarray, sigma_m: float, as_is: bool = False
             ) -> tuple[np.ndarray | None, str]:  # fmt: skip
    """pycolmap's pose-prior bundle adjustment of the pair; returns (T_1_from_2, note) or (None, why).
    as_is: without the anchor images (COLMAP then drops the priors)."""
    import pycolmap

    T_2_from_1 = np.linalg.inv(T_dev)
    X1, z1, z2, ang = triangulate(T_2_from_1[:3, :3], T_2_from_1[:3, 3], bearings(p1, K1), bearings(p2, K2))
    keep = (z1 > 0) & (z2 > 0) & (ang >= MIN_POINT_ANGLE_DEG)
    if keep.sum() < MIN_POINTS:
        return None, f"{int(keep.sum())} points in front"
    p1, p2, X1 = p1[keep], p2[keep], X1[keep]
    rec = pycolmap.Reconstruction()
    centres = [np.zeros(3), T_dev[:3, 3]] + ([] if as_is else anchors(T_dev[:3, 3]))
    views = [(K1, p1), (K2, p2), (K1, np.zeros((0, 2))), (K1, np.zeros((0, 2)))]
    for k, (K, px) in enumerate(views[: len(centres)]):
        w, h = sizes[min(k, 1)]
        pose = T_2_from_1 if k == 1 else np.c_[np.eye(3), -centres[k]]  # cam_from_world; world = camera 1
        rec.add_camera_with_trivial_rig(
            pycolmap.Camera(model="PINHOLE", width=int(w), height=int(h),
                            params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=k + 1)
        )  # fmt: skip
        image = pycolmap.Image(name=f"view{k}", keypoints=np.ascontiguousarray(px), camera_id=k + 1,
                               image_id=k + 1)  # fmt: skip
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(np.asarray(pose)[:3, :4]))
    for i, X in enumerate(X1):
        track = pycolmap.Track()
        track.add_element(1, i)
        track.add_element(2, i)
        rec.add_point3D(X, track)
    options = adjustment_options(LOSS_PX)  # the product's options (twoview/bundle.py)
    config = pycolmap.BundleAdjustmentConfig()
    priors = []
    for k, centre in enumerate(centres):
        config.add_image(k + 1)
        config.set_constant_cam_intrinsics(k + 1)
        prior = pycolmap.PosePrior()
        prior.position = np.asarray(centre, np.float64)
        prior.position_covariance = np.eye(3) * sigma_m**2
        prior.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
        prior.corr_data_id = rec.image(k + 1).data_id
        priors.append(prior)
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2
    try:
        ba = pycolmap.create_pose_prior_bundle_adjuster(
            options, pycolmap.PosePriorBundleAdjustmentOptions(), config, priors, rec
        )
        summary = ba.solve()
    finally:
        pycolmap.logging.minloglevel = level
    if summary.termination_type == pycolmap.BundleAdjustmentTerminationType.FAILURE:
        return None, "BA failed"
    if not as_is and summary.num_residuals != 4 * len(X1) + 6:  # reprojection (2 x 2 per point) + 2 priors
        return None, f"{summary.num_residuals} residuals: the priors are not in the problem"
    err = rec.compute_mean_reprojection_error()
    if not np.isfinite(err) or err > MAX_REPROJ_PX:
        return None, f"diverged ({err:.3g} px)"
    Tw = []
    for k in (1, 2):
        T = np.eye(4)
        T[:3, :4] = rec.image(k).cam_from_world().matrix()
        Tw.append(T)
    T = Tw[0] @ np.linalg.inv(Tw[1])  # T_1_from_2
    return (T, f"{len(X1)} points") if np.isfinite(T).all() else (None, "not finite")


def anchors(c2: np.ndarray) -> list[np.ndarray]:
    """Two centres off the baseline (0 -> c2), perpendicular to it and to each other, at its length."""
    b = float(np.linalg.norm(c2))
    u = c2 / max(b, 1e-12)
    n1 = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    n1 /= np.linalg.norm(n1)
    return [b * n1, b * np.cross(u, n1)]


def sets(root: str):
    r = Path(root)
    out = resolve(str(r / "demon_tum_rgbd"), max_pairs=80)
    out += resolve(f"split:{root}@hololens_dvmvs")
    out += resolve(f"split:{root}@tum_fr1_pairs_lucassheng")
    out += resolve(str(r / "tum_fr3_long_office"), max_pairs=30)
    return out


def _errs(e) -> str:
    return f"rot {e.rotation_deg:.2f} dir {e.translation_angle_deg:.1f} t {e.translation_m:.4f}"


def _row(name: str, lv: str, meth: str, es: list, extra: str) -> str:
    r = np.array([e.rotation_deg for e in es])
    a = np.array([e.translation_angle_deg for e in es])
    t = np.array([e.translation_m for e in es])
    return (f"| {name} | {lv} | {meth} | {np.median(r):.2f} | {r.mean():.2f} | {np.median(a):.2f} | "
            f"{a.mean():.2f} | {np.median(t):.4f} | {t.mean():.4f} | {extra} |")  # fmt: skip


def main(root: str, as_is: bool) -> None:
    rows, subset = [], []
    for si, s in enumerate(sets(root)):
        err = {(lv, m): [] for lv in LEVELS for m in ("device", "prior BA")}
        adjusted = {lv: [] for lv in LEVELS}  # indices of the pairs the adjustment ran on
        t0, n = time.perf_counter(), 0
        for pi, p in enumerate(s):
            n += 1
            rng = np.random.default_rng([SEED, si, pi])
            u_t, u_r = rng.normal(size=3) / np.sqrt(3), rng.normal(size=3) / np.sqrt(3)
            m = match_images(p.images[0], p.images[1])
            rel = estimate_pose(m, p.K[0], p.K[1], mode="matches")
            sizes = [(im.shape[1], im.shape[0]) for im in p.images]
            for lv, (sd, rd) in LEVELS.items():
                T_dev = device_pose(p.T_1_from_2, sd, rd, u_t, u_r)
                ed = relative_pose_error(T_dev, p.T_1_from_2)
                err[(lv, "device")].append(ed)
                T_ba, note = None, rel.reason
                if rel.source == SOURCE_MATCHES:
                    inl = rel.inliers
                    sigma = max(sd * float(np.linalg.norm(T_dev[:3, 3])) / np.sqrt(3), MIN_SIGMA_M)
                    T_ba, note = prior_ba(m.p1[inl], m.p2[inl], p.K[0], p.K[1], sizes, T_dev, sigma, as_is)
                if T_ba is None:
                    T_ba = T_dev
                else:
                    adjusted[lv].append(pi)
                e = relative_pose_error(T_ba, p.T_1_from_2)
                err[(lv, "prior BA")].append(e)
                _say(f"{s.name} {p.name} {lv}: device {_errs(ed)} | BA {_errs(e)} ({note})")
        sec = (time.perf_counter() - t0) / max(n, 1)
        for lv in LEVELS:
            kept = n - len(adjusted[lv])
            rows.append(_row(f"{s.name} ({n})", lv, "device", err[(lv, "device")], "—"))
            rows.append(_row(f"{s.name} ({n})", lv, "prior BA", err[(lv, "prior BA")], str(kept)))
            if adjusted[lv]:
                for meth in ("device", "prior BA"):
                    es = [err[(lv, meth)][i] for i in adjusted[lv]]
                    subset.append(_row(f"{s.name} ({len(es)} of {n})", lv, meth, es, "—"))
        _say(f"== {s.name}: {n} pairs, {sec:.2f} s/pair")
    head = (
        "| set (pairs) | noise | poses | rot. median (°) | rot. mean (°) | dir. median (°) | dir. mean (°) "
        "| transl. median (m) | transl. mean (m) | {} |\n" + "|---" * 10 + "|"
    )
    _say("\nAll pairs (the device pose kept where the adjustment could not run):\n")
    _say(head.format("device pose kept"))
    for row in rows:
        _say(row)
    _say("\nThe pairs the adjustment ran on:\n")
    _say(head.format(""))
    for row in subset:
        _say(row)


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--as-is"]
    main(args[0] if args else "../shared/data/real", "--as-is" in sys.argv[1:])
