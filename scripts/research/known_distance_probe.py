"""Known distance on the synthetic room of tests/twoview/test_scale_hint.py: per pair of pixels, the true
distance as the hint, and what comes out (translation / true baseline, each point's 3D error, the median
depth against the truth with the scale step alone and with the defaults, scale_warning), plus the pose's
own error and the triangulated inliers' depth against the truth; `--near X,Y` lists the matched points
nearest to a pixel (the first look at why a point lands off its surface).

    OMP_NUM_THREADS=1 python scripts/research/known_distance_probe.py
    OMP_NUM_THREADS=1 python scripts/research/known_distance_probe.py --near 260,100
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from plana3r_core import pipeline
from plana3r_core.data.cameras import CameraConfig
from plana3r_core.data.synthetic import HELDOUT_SEED_BASE, SyntheticConfig, generate_pair
from plana3r_core.export.summary import build_summary
from plana3r_core.metrics import relative_pose_error
from plana3r_core.model import load_model
from plana3r_core.options import ReconstructOptions

PAIRS = [((60, 120), (260, 100)), ((120, 220), (40, 100)), ((40, 100), (100, 200)),
         ((100, 40), (100, 200)), ((40, 100), (120, 30)), ((80, 160), (180, 20)), ((120, 30), (100, 40)),
         ((140, 40), (180, 20)), ((120, 220), (60, 180)), ((80, 20), (40, 80)), ((100, 40), (80, 160)),
         ((120, 220), (80, 20))]  # fmt: skip


def say(text: str) -> None:
    sys.stdout.write(text + "\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--near", help="X,Y: the matched points nearest to this pixel of view 1")
    args = ap.parse_args()
    p = generate_pair(HELDOUT_SEED_BASE + 104, SyntheticConfig(camera=CameraConfig(width=320, height=240)))
    images = [(p["rgb"][v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for v in range(2)]
    K = [p["K"][v].double().numpy() for v in range(2)]
    depth = [p["depth"][v].numpy().astype(np.float64) for v in range(2)]
    T12 = p["T_1_from_2"].double().numpy()
    b = float(np.linalg.norm(T12[:3, 3]))
    model = load_model("tiny")

    def gt(x: int, y: int) -> np.ndarray:
        return depth[0][y, x] * np.linalg.solve(K[0], [x, y, 1.0])

    def ratio(r) -> list[float]:
        out = []
        for v in range(2):
            ok = (r.views[v].depth > 0) & (depth[v] > 0)
            out.append(round(float(np.median(r.views[v].depth[ok] / depth[v][ok])), 4))
        return out

    seen = {}
    real = pipeline._scale

    def keep(run):
        seen["run"] = run
        real(run)

    pipeline._scale = keep
    plain = pipeline.reconstruct(images, K, model, ReconstructOptions(refine=False, depth_shape="off"))
    pipeline._scale = real
    geo = seen["run"].twoview[0]
    e = relative_pose_error(plain.views[1].T_1_from_k, T12)
    px = geo.pixels_1
    z_true = depth[0][np.rint(px[:, 1]).astype(int).clip(0, 239), np.rint(px[:, 0]).astype(int).clip(0, 319)]
    z_tri = geo.points_1[:, 2] * b / np.linalg.norm(geo.T_1_from_2[:3, 3])  # at the true baseline
    say(f"pose: rotation {e.rotation_deg:.2f} deg, direction {e.translation_angle_deg:.2f} deg; "
          f"{len(px)} inliers, triangulated depth at the true baseline / truth: median "
          f"{np.median(z_tri / z_true):.4f}")  # fmt: skip
    if args.near:
        x, y = (float(v) for v in args.near.split(","))
        d = np.linalg.norm(px - [x, y], axis=1)
        for i in np.argsort(d)[:12]:
            say(f"  {d[i]:6.1f} px  triangulated z {z_tri[i]:.3f}  true z {z_true[i]:.3f}")
        return
    say("p q | t/true | point errors | depth, scale alone | depth, defaults | warning")
    for P, Q in PAIRS:
        hint = {"known_distance": {"p": P, "q": Q, "distance_m": float(np.linalg.norm(gt(*P) - gt(*Q)))}}
        alone = pipeline.reconstruct(images, K, model, ReconstructOptions(refine=False, depth_shape="off",
                                                                          scale=hint))  # fmt: skip
        full = pipeline.reconstruct(images, K, model, ReconstructOptions(scale=hint))
        s = build_summary(alone)
        t = np.linalg.norm(alone.views[1].T_1_from_k[:3, 3]) / b
        err = [np.linalg.norm(np.subtract(X, gt(*xy))) / np.linalg.norm(gt(*xy)) for X, xy in
               zip(s.scale.points_m, (P, Q), strict=True)]  # fmt: skip
        say(f"{P} {Q} | {t:.4f} | {err[0]:.3f} {err[1]:.3f} | {ratio(alone)} | {ratio(full)} | "
              f"{(s.scale_warning or '-')[:70]}")  # fmt: skip


if __name__ == "__main__":
    main()
