"""Gravity rows of `plana3r eval --gravity`: the angle of each method's up to view 1's true floor normal.

Truth: `evaluation.gt_planes.true_floor_normal` of view 1's true depth (the largest horizontal surface;
pairs without one are not scored).  Rows, all from the same reconstruction (`Gravity.extras["inputs"]`, so
the variants of the estimator see exactly the product's segments, rotations, floor and primitives):

* `lines (product)` — `Reconstruction.gravity` as shipped (its fall-backs included);
* `lines, view 1 only` — the same estimator on view 1's segments alone;
* `lines, support only` — no checks: the candidate with the most line support;
* `lines, no network vote`, `lines, no triple check` — the product with one check off;
* `lines + views vote` — the views' agreement check switched on (off in the product);
* `lines, true rotation` — the views fused through the true relative rotation instead of the pipeline's;
* `floor in the matches`, `network's primitives`, `network's floor instance` — those alone (the camera's
  up where they give none, as a product would);
* `camera upright` — the camera's own −y axis.

Summary per row: median, p90, share within 2° and 5°; for the product also the sources, the gravity
step's time per pair and the vanishing points as a check of the pose step: the relative rotation's error
where view 2's own vertical agrees with view 1's through it (within `room.gravity.AGREE_DEG`) and where not.
"""

from __future__ import annotations

import numpy as np

from plana3r_core.room.frame import CAMERA_UP
from plana3r_core.room.gravity import AGREE_DEG

PRODUCT = "lines (product)"
ROWS = (
    PRODUCT,
    "lines, view 1 only",
    "lines, support only",
    "lines, no network vote",
    "lines, no triple check",
    "lines + views vote",
    "lines, true rotation",
    "floor in the matches",
    "network's primitives",
    "network's floor instance",
    "camera upright",
)


def _deg(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _floor_instance(recon) -> np.ndarray | None:
    from plana3r_core.twoview.floor import floor_from_planes

    pl = next((q for q in recon.planes if getattr(q, "floor", False) or getattr(q, "kind", "") == "floor"),
              None)  # fmt: skip
    if pl is not None:
        return np.asarray(pl.normal, np.float64)
    cue = floor_from_planes(recon.planes)
    return None if cue is None else cue.normal


def gravity_row(recon, pair) -> dict | None:
    """One pair's angles (degrees) per row, or None without a true floor / a gravity step."""
    from dataclasses import replace

    from plana3r_core.evaluation.gt_planes import true_floor_normal
    from plana3r_core.room.gravity import estimate_gravity, network_up

    g = recon.gravity
    if g is None or pair.depth[0] is None or "inputs" not in g.extras:
        return None
    truth = true_floor_normal(pair.depth[0], pair.K[0])
    if truth is None:
        return None
    inp = g.extras["inputs"]
    ups = {PRODUCT: g.up}
    ups["lines, view 1 only"] = estimate_gravity(replace(inp, segments=inp.segments[:1],
                                                         R_1_from=inp.R_1_from[:1])).up  # fmt: skip
    ups["lines, support only"] = estimate_gravity(inp, w_triple=0.0, w_floor=0.0, w_network=0.0).up
    ups["lines, no network vote"] = estimate_gravity(inp, w_network=0.0).up
    ups["lines, no triple check"] = estimate_gravity(inp, w_triple=0.0).up
    ups["lines + views vote"] = estimate_gravity(inp, w_views=1.0).up
    if len(inp.R_1_from) == 2:
        ups["lines, true rotation"] = estimate_gravity(replace(inp, R_1_from=[np.eye(3),
                                                                 pair.T_1_from_2[:3, :3]])).up  # fmt: skip
    found = {
        "floor in the matches": inp.floor_normal,
        "network's primitives": network_up(inp.network_normals, inp.network_areas)[0],
        "network's floor instance": _floor_instance(recon),
    }
    for name, up in found.items():
        ups[name] = CAMERA_UP if up is None else up
    ups["camera upright"] = CAMERA_UP
    row = {name: _deg(up, truth) for name, up in ups.items()}
    row["found"] = {name: up is not None for name, up in found.items()}
    row["source"], row["confidence"], row["n_segments"] = g.source, float(g.confidence), int(g.n_segments)
    row["ms"] = float(recon.timings_ms.get("gravity", float("nan")))
    if len(recon.views) == 2:  # the vanishing points as a check of the relative rotation
        R = recon.views[1].T_1_from_k[:3, :3].T @ pair.T_1_from_2[:3, :3]
        row["rotation_error_deg"] = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
        row["view_vertical_deg"] = g.extras.get("view_vertical_deg", {}).get(1)
    return row


def gravity_summary(rows: list[dict]) -> dict:
    out: dict = {"pairs": len(rows)}
    for name in ROWS:
        v = np.array([r[name] for r in rows if name in r], float)
        if v.size:
            out[name] = {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
                         "within_2": float(np.mean(v <= 2)), "within_5": float(np.mean(v <= 5)),
                         "n": int(v.size)}  # fmt: skip
    out["sources"] = {s: sum(r["source"] == s for r in rows) for s in ("lines", "floor", "network", "none")}
    out["found"] = {k: sum(r["found"][k] for r in rows) for k in rows[0]["found"]} if rows else {}
    out["gravity_ms_median"] = float(np.median([r["ms"] for r in rows])) if rows else float("nan")
    check = [
        (r["view_vertical_deg"], r["rotation_error_deg"])
        for r in rows
        if r.get("view_vertical_deg") is not None
    ]
    for name, sel in (("agree", lambda a: a <= AGREE_DEG), ("disagree", lambda a: a > AGREE_DEG)):
        e = np.array([err for a, err in check if sel(a)] or [np.nan], float)
        out[f"rotation_{name}"] = {"n": int(np.isfinite(e).sum()), "median": float(np.median(e)),
                                   "p90": float(np.percentile(e, 90))}  # fmt: skip
    return out


def format_gravity_table(result: dict) -> str:
    """The gravity table (docs/runs/2026-12-25-gravity.md): one line per row of the product's method."""
    from plana3r_core.evaluation.tables import fmt as _fmt
    from plana3r_core.evaluation.tables import markdown as _markdown

    blocks = []
    for method, m in result["methods"].items():
        gs = m.get("gravity")
        if not gs or not gs["pairs"]:
            continue
        lines = []
        for name in ROWS:
            if name not in gs:
                continue
            s = gs[name]
            found = gs["found"].get(name)
            found = "—" if found is None else f"{found}/{gs['pairs']}"
            lines.append([name, s["n"], _fmt(s["median"], 1), _fmt(s["p90"], 1), f"{s['within_2']:.0%}",
                          f"{s['within_5']:.0%}", found])  # fmt: skip
        src = ", ".join(f"{k} {v}" for k, v in gs["sources"].items())
        rot = "; ".join(
            f"pose rotation error where view 2's own vertical {k}s with view 1's: median "
            f"{_fmt(gs[f'rotation_{k}']['median'], 2)}°, p90 {_fmt(gs[f'rotation_{k}']['p90'], 1)}° "
            f"({gs[f'rotation_{k}']['n']} pairs)"
            for k in ("agree", "disagree")
            if f"rotation_{k}" in gs
        )
        title = (f"**{result['name']}** gravity, {method}: {gs['pairs']} pairs with a true horizontal "
                 f"surface; product sources: {src}; gravity step {gs['gravity_ms_median']:.0f} ms/pair "
                 f"(median); {rot}")  # fmt: skip
        cols = ["up from", "pairs", "median (°)", "p90 (°)", "within 2°", "within 5°", "found"]
        blocks.append(_markdown(title, cols, lines))
    return "\n\n".join(blocks)
