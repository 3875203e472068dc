"""Research probe: the focal length from the matches alone (no network) on the real evaluation split.

For every pair of `split:ROOT` (demon_tum_rgbd all 80, hololens_dvmvs frames >= 100, tum_fr1): SIFT matches
(`twoview.match`), `twoview.focal.estimate_focal` with the principal point at the image centre, and the
relative error of the focal length used (the estimate when reliable, else the prior 1.2 x the long side)
against the pair's true fx.  Prints one line per pair (reason, standard error, cost-profile rise) and a
summary per set; used to choose `focal.MIN_PROFILE_RISE` (docs/quality.md, "Run 9, 2026-12-21").

    python scripts/research/focal_from_matches.py ../shared/data/real
"""

from __future__ import annotations

import sys
import time

import numpy as np

from plana3r_core.evaluation.pairs import resolve
from plana3r_core.twoview.focal import estimate_focal
from plana3r_core.twoview.match import match_images


def main(root: str) -> None:
    for s in resolve(f"split:{root}"):
        errs, prior_errs, used, seconds = [], [], 0, 0.0
        for p in s:
            h, w = p.images[0].shape[:2]
            f_true, prior = p.K[0][0, 0], 1.2 * max(w, h)
            m = match_images(p.images[0], p.images[1])
            t0 = time.perf_counter()
            e = estimate_focal([m], (w, h), ((w - 1) / 2, (h - 1) / 2))
            seconds += time.perf_counter() - t0
            f = e.focal_px if e.reliable else prior
            used += e.reliable
            errs.append(abs(f / f_true - 1))
            prior_errs.append(abs(prior / f_true - 1))
            _say(f"{p.name} {w}x{h} f_true={f_true:.0f} matches={len(m)} used={e.reliable} "
                 f"f={e.focal_px} sd={e.log_sd} rise={e.profile_rise} | {e.reason}")  # fmt: skip
        _say(f"== {s.name}: {len(errs)} pairs, estimate used on {used}, focal error median "
             f"{np.median(errs):.3f} (prior {np.median(prior_errs):.3f}), "
             f"{seconds / max(len(errs), 1):.2f} s/pair")  # fmt: skip


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/real")
