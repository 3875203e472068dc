"""Research probe: the focal length from the matches alone (no network) on the real evaluation sets.

For every pair of `split:ROOT` (demon_tum_rgbd all 80, hololens_dvmvs frames >= 100, tum_fr1) and 30 pairs of
tum_fr3_long_office: SIFT matches (`twoview.match`), then the focal length of each row and the relative pose
of the matches with it (`twoview.pose.estimate_pose`, auto mode: what the pipeline's two-view stage does):

* `true`: the pair's fx;
* `prior`: 1.2 x the long side (COLMAP's, the product's prior until Run 11);
* `direct`: steps 1-3 of `twoview.focal` only (the matches alone; the prior where they do not decide);
* `rule`: `twoview.focal.estimate_focal` as shipped (step 4 adds the prior where the matches do not decide;
  the probe calls its two parts itself to share steps 1-3 between the two priors);
* `phone`, `phone+rule`: the same with a 26 mm-equivalent phone camera as the prior
  (`inputs.photo.PRIOR_F35_MM`, the product's prior since Run 11).

Prints one line per pair and a summary per set: focal error |f / f_true - 1| (median, mean, share within
10 %), the rotation error median of the matches' pose over the pairs where every row has one, and how many
pairs the row's focal length is further from the truth than the prior's.  Used for docs/quality.md "Run 10,
2026-12-22" (and "Run 9" with its earlier rule).

    python scripts/research/focal_from_matches.py ../shared/data/real
"""

from __future__ import annotations

import copy
import math
import sys
import time

import numpy as np

from plana3r_core.evaluation.evaluate import COLMAP_FOCAL_FACTOR as PRIOR_FOCAL_FACTOR  # the Run 10 prior
from plana3r_core.evaluation.pairs import resolve
from plana3r_core.inputs.photo import FULL_FRAME_DIAGONAL_MM
from plana3r_core.inputs.photo import PRIOR_F35_MM as PHONE_F35_MM  # the product's prior since Run 11
from plana3r_core.twoview.focal import _direct, _with_prior
from plana3r_core.twoview.match import match_images
from plana3r_core.twoview.pose import estimate_pose

ROWS = ("true", "prior", "direct", "rule", "phone", "phone+rule")
FR3_PAIRS = 30


def _centred_k(f: float, w: int, h: int) -> np.ndarray:
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def _rotation_error(m, f: float, w: int, h: int, R_true: np.ndarray) -> float | None:
    rel = estimate_pose(m, _centred_k(f, w, h), _centred_k(f, w, h), "auto")
    if rel.R is None:
        return None
    return math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(rel.R @ R_true.T) - 1) / 2))))


def _focals(m, w: int, h: int, f_true: float) -> tuple[dict[str, float], str]:
    centre = ((w - 1) / 2, (h - 1) / 2)
    prior = PRIOR_FOCAL_FACTOR * max(w, h)
    phone = PHONE_F35_MM * math.hypot(w, h) / FULL_FRAME_DIAGONAL_MM
    direct, seed = _direct([m], (w, h), centre)  # estimate_focal's steps 1-3, then step 4 with each prior
    rule, phone_rule = (
        direct
        if direct.reliable or seed is None
        else _with_prior(copy.copy(direct), seed, max(w, h), centre, f)
        for f in (prior, phone)
    )
    fs = {
        "true": f_true,
        "prior": prior,
        "direct": direct.focal_px if direct.reliable else prior,
        "rule": rule.focal_px if rule.reliable else prior,
        "phone": phone,
        "phone+rule": phone_rule.focal_px if phone_rule.reliable else phone,
    }
    return fs, rule.reason


def main(root: str) -> None:
    sets = resolve(f"split:{root}") + resolve(f"{root}/tum_fr3_long_office", max_pairs=FR3_PAIRS)
    for s in sets:
        focal_err = {k: [] for k in ROWS}
        rot = {k: [] for k in ROWS}
        worse = dict.fromkeys(ROWS, 0)
        seconds = 0.0
        for p in s:
            h, w = p.images[0].shape[:2]
            f_true = float(p.K[0][0, 0])
            R_true = np.asarray(p.T_1_from_2)[:3, :3].T  # rotation of T_2_from_1
            m = match_images(p.images[0], p.images[1])
            t0 = time.perf_counter()
            fs, reason = _focals(m, w, h, f_true)
            seconds += time.perf_counter() - t0
            errs = {k: _rotation_error(m, f, w, h, R_true) if len(m) >= 15 else None for k, f in fs.items()}
            for k, f in fs.items():
                focal_err[k].append(abs(f / f_true - 1))
                worse[k] += abs(math.log(f / f_true)) > abs(math.log(fs["prior"] / f_true)) + 1e-6
            if all(e is not None for e in errs.values()):
                for k, e in errs.items():
                    rot[k].append(e)
            cells = " ".join(f"{k}={fs[k]:.0f}/{'-' if errs[k] is None else f'{errs[k]:.2f}'}" for k in ROWS)
            _say(f"{p.name} {w}x{h} matches={len(m)} {cells} | {reason}")
        _say(f"== {s.name}: {len(focal_err['true'])} pairs, {seconds / max(len(s), 1):.2f} s/pair (focal)")
        for k in ROWS:
            fe = np.asarray(focal_err[k])
            r = np.asarray(rot[k])
            _say(f"   {k:10s} focal error median {np.median(fe):.3f} mean {fe.mean():.3f} within 10 % "
                 f"{np.mean(fe <= 0.1):.2f} | rotation median {np.median(r) if r.size else float('nan'):.2f} "
                 f"(n={r.size}) | further from the truth than the prior: {worse[k]}")  # fmt: skip


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/real")
