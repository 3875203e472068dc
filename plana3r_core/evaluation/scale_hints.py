"""Scale hints taken from the ground truth, for `plana3r eval --scale-hint` (docs/quality.md "known scale").

* `baseline`: the true distance between the two camera centres;
* `known-distance`: two valid GT pixels of view 1 whose 3D points are at least `MIN_DISTANCE_M` apart, drawn
  with a fixed seed (`SEED` + the pair's index), and their true distance;
* `poses`: the true poses (camera 1 = the world: [I, T_1_from_2]).

A pair for which the hint cannot be formed (a baseline under the accepted range, no GT depth in view 1, no
two GT points far enough apart) runs without a hint; the rows count those (`hint_missing`).
"""

from __future__ import annotations

import numpy as np

from plana3r_core.options import BASELINE_RANGE_M, DISTANCE_RANGE_M, MIN_POINT_SEPARATION_PX

HINTS = ("none", "baseline", "known-distance", "poses")
SEED = 27
MIN_DISTANCE_M = 1.0
TRIES = 500


def parse_hints(spec: str | None) -> list[str] | None:
    if not spec:
        return None
    out = [h.strip() for h in spec.split(",") if h.strip()]
    bad = [h for h in out if h not in HINTS]
    if bad:
        raise ValueError(f"--scale-hint: {bad} not in {list(HINTS)} (comma-separated)")
    return out


def known_distance_from_gt(depth: np.ndarray, K: np.ndarray, seed: int) -> dict | None:
    """Two valid GT pixels >= MIN_DISTANCE_M apart in 3D (seeded draw), as a known_distance hint."""
    ok = np.isfinite(depth) & (depth > 1e-3) & (depth <= 10.0)
    v, u = np.nonzero(ok)
    if len(u) < 2:
        return None
    rng = np.random.default_rng(seed)
    Kinv = np.linalg.inv(K)
    for _ in range(TRIES):
        i, j = rng.integers(0, len(u), 2)
        p, q = np.array([u[i], v[i]], float), np.array([u[j], v[j]], float)
        if np.linalg.norm(p - q) < 2 * MIN_POINT_SEPARATION_PX:
            continue
        X = depth[v[i], u[i]] * (Kinv @ [p[0], p[1], 1.0])
        Y = depth[v[j], u[j]] * (Kinv @ [q[0], q[1], 1.0])
        d = float(np.linalg.norm(X - Y))
        if MIN_DISTANCE_M <= d <= DISTANCE_RANGE_M[1]:
            return {"known_distance": {"view": 0, "p": p.tolist(), "q": q.tolist(), "distance_m": d}}
    return None


def hint_from_gt(kind: str, pair, index: int) -> dict | None:
    """The options.scale object of `kind` for an EvalPair (None: no hint for this pair)."""
    if kind == "none":
        return None
    if kind == "baseline":
        b = float(np.linalg.norm(pair.T_1_from_2[:3, 3]))
        return {"baseline_m": b} if BASELINE_RANGE_M[0] <= b <= BASELINE_RANGE_M[1] else None
    if kind == "poses":
        return {"poses": [np.eye(4).tolist(), np.asarray(pair.T_1_from_2, np.float64).tolist()]}
    if pair.depth[0] is None:
        return None
    return known_distance_from_gt(np.asarray(pair.depth[0], np.float64), np.asarray(pair.K[0]), SEED + index)
