"""Run a model and the baselines over pair sets; summarise depth, pose and segmentation metrics.

The model runs through the product path, `pipeline.reconstruct` (preprocess → network → HPPA → render at
the uploaded resolution → merge → segmentation), so the numbers are those a user gets.  Depth metrics
(`plana3r_core.metrics.depth_metrics`, metric, no scale alignment) compare the rendered depth with the GT
depth on the GT's valid pixels; `coverage` says how many of them the prediction covers.  Segmentation
(RI / VOI / SC) needs GT plane labels, i.e. synthetic pairs only.

Baselines of the same run (see baselines.py): "identity + median depth" (identity pose, one constant depth =
the median GT depth of the set, one label for the whole image) and "SIFT + essential" (rotation and
translation direction only).  A failed classical estimate counts as the identity rotation and a 90°
translation-angle error (and is counted in `failures`); a failed reconstruction of the model counts as the
identity pose and an empty depth map (coverage 0).  The constant-depth baseline is scored on every 2nd GT
pixel (memory).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from plana3r_core.evaluation.baselines import constant_depth, identity_pose, sift_essential_pose
from plana3r_core.evaluation.pairs import EvalPair, PairSet
from plana3r_core.evaluation.tables import fmt as _fmt
from plana3r_core.evaluation.tables import markdown as _markdown
from plana3r_core.metrics import depth_metrics, relative_pose_error, segmentation_metrics, summarize_pose
from plana3r_core.metrics.pose import PoseErrors

log = logging.getLogger(__name__)

MODEL = "model"
TRIVIAL = "identity + median depth"
CLASSICAL = "SIFT + essential (RANSAC)"


@dataclass
class _Acc:
    depth: list[dict] = field(default_factory=list)
    depth_view1: list[dict] = field(default_factory=list)
    pose: list[PoseErrors] = field(default_factory=list)
    seg: list[dict] = field(default_factory=list)
    failures: int = 0
    seconds: float = 0.0
    metric_translation: bool = True
    translation_angle: bool = True
    constant_depth_m: float | None = None
    scale_ratio: list[float] = field(default_factory=list)  # per pair: median of pred / GT depth
    floor: list[dict] = field(default_factory=list)  # per pair with GT depth of view 1 (floor rows)
    room: list[dict] = field(default_factory=list)  # per pair with GT depth of view 1 (snap rows)
    focal_error: list[float] = field(default_factory=list)  # per pair: |f used / f true - 1| of view 1
    focal_from_matches: int = 0  # pairs whose focal length came from the matches
    scale_hint: str | None = None  # `--scale-hint` kind of this row (None: no hint column)
    hint_missing: int = 0  # pairs the hint could not be formed for (run without one)
    scale_warnings: int = 0  # pairs whose result.json has a scale_warning
    pose_flags: int = 0  # poses hint: pairs whose device pose the photos contradicted
    gravity: list[dict] | None = None  # --gravity: per pair with a true floor (evaluation.gravity)

    def summary(self) -> dict:
        out: dict = {"failures": self.failures, "seconds_per_pair": self.seconds / max(len(self.pose), 1)}
        if self.constant_depth_m is not None:
            out["constant_depth_m"] = self.constant_depth_m
        if self.depth:
            keys = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3", "coverage")
            out["depth"] = {k: _nanmean([d[k] for d in self.depth]) for k in keys}
            out["depth"]["views"] = len(self.depth)
            if self.scale_ratio:
                out["depth"]["scale_ratio_median"] = float(np.nanmedian(self.scale_ratio))
        if self.depth_view1:
            out["depth_view1"] = {
                k: _nanmean([d.get(k, float("nan")) for d in self.depth_view1])
                for k in ("abs_rel", "delta1", "abs_rel_aligned")
            }
        if self.scale_hint is not None:
            out["scale_hint"] = {"kind": self.scale_hint, "missing": self.hint_missing,
                                 "warnings": self.scale_warnings, "pose_flags": self.pose_flags}  # fmt: skip
        if self.pose:
            s = asdict(summarize_pose(self.pose))
            if not self.metric_translation:
                for k in ("translation_median_m", "translation_mean_m", "translation_acc"):
                    s.pop(k)
            if not self.translation_angle:
                for k in (
                    "translation_angle_median_deg",
                    "translation_angle_mean_deg",
                    "translation_angle_acc",
                ):
                    s.pop(k)
            out["pose"] = s
        if self.scale_ratio:
            r = np.asarray(self.scale_ratio, float)
            r = r[np.isfinite(r)]
            out["scale_within_15"] = float(np.mean(np.abs(r - 1) <= 0.15)) if r.size else float("nan")
        if self.floor:
            out["floor"] = _floor_summary(self.floor)
        if self.room:
            from plana3r_core.evaluation.room import summarise

            out["room"] = summarise(self.room)
        if self.focal_error:
            fe = np.asarray(self.focal_error)
            out["focal"] = {
                "error_median": float(np.median(fe)), "error_mean": float(np.mean(fe)),
                "within_10pct": float(np.mean(fe <= 0.1)), "from_matches": self.focal_from_matches,
                "pairs": len(fe),
            }  # fmt: skip
        if self.gravity is not None:
            from plana3r_core.evaluation.gravity import gravity_summary

            out["gravity"] = gravity_summary(self.gravity)
        if self.seg:
            out["segmentation"] = {k: float(np.mean([d[k] for d in self.seg])) for k in ("RI", "VOI", "SC")}
            out["segmentation"]["views"] = len(self.seg)
        return out


def _floor_summary(rows: list[dict]) -> dict:
    """Found / real-floor counts of both detectors and the floor-instance numbers over the pairs."""

    def med(key: str) -> float:
        v = [r[key] for r in rows if r.get(key) is not None]
        return float(np.median(v)) if v else float("nan")

    out = {"pairs": len(rows), "gt_floor": sum(r["gt_floor"] for r in rows)}
    for det in ("photos", "planes"):
        out[f"{det}_found"] = sum(r[f"{det}_found"] for r in rows)
        out[f"{det}_real"] = sum(r[f"{det}_real"] for r in rows)
    out["fused"] = sum(r.get("fused", False) for r in rows)
    for key in ("instances_before", "instances_after", "normal_deg_before", "normal_deg_after"):
        out[key] = med(key)
    return out


def _nanmean(values: list[float]) -> float:
    a = np.asarray(values, float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _rot_angle_deg(T: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))


def mode_name(pose: str, refine: bool) -> str:
    """The method name of one pipeline mode in the tables (MODEL for the product default)."""
    return f"{MODEL} (pose={pose}, {'refine' if refine else 'no refine'})"


INTRINSICS = ("true", "prior", "matches", "colmap", "colmap+matches")
"""--intrinsics: the pair's K / the prior (a 26 mm-equivalent camera, `inputs.photo.prior_intrinsics`) / the
prior + focal step / COLMAP's 1.2 x the long side instead of the prior, without and with the focal step (the
product's prior until Run 11, kept as a measured alternative; docs/runs/2026-12-25-speed.md)."""
COLMAP_FOCAL_FACTOR = 1.2  # COLMAP's default focal length, as a multiple of the long side


def _intrinsics_variant(name: str, opts, kind: str):
    """(method name, options, kind) of one --intrinsics row."""
    return (
        f"{name} [K={kind}]",
        opts.model_copy(update={"focal_from_matches": kind.endswith("matches")}),
        kind,
    )


def colmap_intrinsics(image: np.ndarray) -> np.ndarray:
    """K of the `colmap` rows: fx = fy = COLMAP_FOCAL_FACTOR x the long side, the principal point at the
    centre."""
    from plana3r_core.inputs.photo import centred

    h, w = image.shape[:2]
    c = centred(COLMAP_FOCAL_FACTOR * max(w, h), w, h)
    return np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]])


def evaluate_set(
    model,
    pairs: PairSet,
    *,
    render_backend: str | None = None,
    options=None,
    with_baselines: bool = True,
    modes: list[tuple[str, bool]] | None = None,
    floor_rows: bool = False,
    intrinsics: list[str] | None = None,
    scale_hints: list[str] | None = None,
    depth_shapes: list[str] | None = None,
    snaps: list[str] | None = None,
    gravity_rows: bool = False,
    partial=None,
) -> dict:
    """Evaluate `model` (in each (pose, refine) mode of `modes`, or with each GT scale hint of `scale_hints`
    (evaluation.scale_hints); default: `options` as given) and the baselines on every pair of `pairs`.
    `floor_rows`: every row with the floor prior off and on.  `intrinsics` (INTRINSICS): rows per mode with
    the pair's true K, with the prior instead (`inputs.photo.prior_intrinsics`, intrinsics_source "prior",
    no focal step) and with the prior and the focal length from the matches (docs/twoview.md); None: the
    true K only.  depth_shapes: every row once per options.depth_shape mode (None: `options`' own).
    snaps: every row once per snapping mode, "off" / "on" (options.snap.enabled), with the room numbers of
    view 1 (evaluation.room: planes against the true planes, the floor; None: no room rows).
    gravity_rows: the gravity rows of every row's reconstructions (evaluation.gravity).
    partial(summary) is called every 10 pairs with the summary so far (the baselines'
    constant depth excepted)."""
    from plana3r_core.options import ReconstructOptions

    options = options or ReconstructOptions(model=model.config.name)
    if scale_hints and (floor_rows or intrinsics):
        raise ValueError("scale hints run alone: not with the floor rows or the intrinsics rows")
    hint_of: dict[str, str] = {}
    variants = {MODEL: options} if not modes else {
        mode_name(pose, refine): options.model_copy(update={"pose": pose, "refine": refine})
        for pose, refine in modes
    }  # fmt: skip
    if scale_hints:
        variants = {f"{MODEL} (scale hint: {h})": options for h in scale_hints}
        hint_of = {f"{MODEL} (scale hint: {h})": h for h in scale_hints}
    if depth_shapes:  # every row once per depth-shape mode (plana3r eval --depth-shape off,always)
        hint_of = {f"{n}, depth shape {m}": h for n, h in hint_of.items() for m in depth_shapes}
        variants = {f"{n}, depth shape {m}": o.model_copy(update={"depth_shape": m})
                    for n, o in variants.items() for m in depth_shapes}  # fmt: skip
    if snaps:  # every row once per snapping mode (plana3r eval --snap off,on)
        hint_of = {f"{n}, snap {m}": h for n, h in hint_of.items() for m in snaps}
        variants = {f"{n}, snap {m}": o.model_copy(update={"snap": o.snap.model_copy(
                    update={"enabled": m == "on"})}) for n, o in variants.items() for m in snaps}  # fmt: skip
    if floor_rows:  # every mode off and on (plana3r eval --floor-prior)
        variants = {k: v for name, o in variants.items() for k, v in (
            (name, o.model_copy(update={"floor_prior": False})),
            (f"{name} + floor prior", o.model_copy(update={"floor_prior": True})))}  # fmt: skip
    kinds = {name: "true" for name in variants}
    if intrinsics:
        rows_ = [_intrinsics_variant(name, opts, k) for name, opts in variants.items() for k in intrinsics]
        variants = {n: o for n, o, _ in rows_}
        kinds = {n: k for n, _, k in rows_}
    acc = {name: _Acc(scale_hint=hint_of.get(name)) for name in variants}
    for a in acc.values() if gravity_rows else ():
        a.gravity = []
    acc |= {TRIVIAL: _Acc(translation_angle=False), CLASSICAL: _Acc(metric_translation=False)}
    gt_sub: list[np.ndarray] = []  # every 2nd GT pixel, for the constant-depth baseline
    gt_first: list[bool] = []  # gt_sub[i] is of view 1
    gt_labels: list[np.ndarray] = []
    rows = []
    t_start = time.perf_counter()
    for i, p in enumerate(pairs):
        gt_fl = _gt_floor(p) if floor_rows or snaps else None
        gt_room = _gt_room(p, gt_fl) if snaps else None
        row: dict = {"pair": p.name, "overlap": p.overlap, "gt_rot_deg": _rot_angle_deg(p.T_1_from_2),
                     "gt_baseline_m": float(np.linalg.norm(p.T_1_from_2[:3, 3]))}  # fmt: skip
        for name, opts in variants.items():
            sub = row.setdefault(name, {})
            if name in hint_of:
                opts = _with_gt_hint(opts, hint_of[name], p, i, acc[name], sub)
            _model_pair(model, p, opts, render_backend, acc[name], sub, kinds[name],
                        gt_fl if floor_rows else False, gt_room)  # fmt: skip
            if "error" in sub:  # also at the pair's level: one place to look for broken pairs
                row.setdefault("error", sub["error"])
        for v in range(2):
            if p.depth[v] is not None:
                g = p.depth[v][::2, ::2]
                gt_sub.append(g[(g > 1e-3) & (g <= 10.0) & np.isfinite(g)])
                gt_first.append(v == 0)
            if p.labels[v] is not None:
                gt_labels.append(p.labels[v])
        if with_baselines:
            _baselines(p, acc, row)
        rows.append(row)
        if (i + 1) % 10 == 0 or i + 1 == len(pairs):
            log.info("%s: %d/%d pairs (%.0f s)", pairs.name, i + 1, len(pairs), time.perf_counter() - t_start)
            if partial is not None:  # the summary so far (a long run can be read before it ends)
                partial({"name": pairs.name, "pairs": len(rows), "per_pair": rows,
                         "methods": {n: a.summary() for n, a in acc.items() if a.pose}})  # fmt: skip
    if with_baselines:
        _constant_depth_baseline(acc[TRIVIAL], gt_sub, gt_first, gt_labels)
    methods = {name: a.summary() for name, a in acc.items() if a.pose}
    return {"name": pairs.name, "description": pairs.description, "pairs": len(rows), "methods": methods,
            "per_pair": rows}  # fmt: skip


def _with_gt_hint(options, kind: str, p: EvalPair, index: int, acc: _Acc, row: dict):
    """options with the GT scale hint of `kind` for pair p (unchanged where none can be formed)."""
    from pydantic import ValidationError

    from plana3r_core.evaluation.scale_hints import hint_from_gt
    from plana3r_core.options import ScaleHint

    hint = hint_from_gt(kind, p, index)
    if hint is not None:
        try:
            scale = ScaleHint.model_validate(hint)
            scale.check_views([(im.shape[1], im.shape[0]) for im in p.images])
            return options.model_copy(update={"scale": scale})
        except (ValidationError, ValueError) as err:
            row["hint_error"] = str(err).splitlines()[0]
    if kind != "none":
        acc.hint_missing += 1
    return options


def _scale_ratio(preds: list[np.ndarray], gts: list[np.ndarray | None]) -> float:
    """Median over the GT-valid pixels (0 < GT ≤ 10 m, prediction > 0) of both views of pred / GT depth."""
    r = []
    for pred, gt in zip(preds, gts, strict=True):
        if gt is not None:
            ok = np.isfinite(gt) & (gt > 1e-3) & (gt <= 10.0) & np.isfinite(pred) & (pred > 0)
            r.append(pred[ok] / gt[ok])
    r = np.concatenate(r) if r else np.empty(0)
    return float(np.median(r)) if r.size else float("nan")


def _gt_room(p: EvalPair, gt_fl):
    """(GT floor, GT plane labels) of view 1 for the room rows; None without GT depth."""
    from plana3r_core.evaluation.room import gt_plane_labels

    if p.depth[0] is None:
        return None
    return gt_fl, gt_plane_labels(p.depth[0], p.K[0])


def _gt_floor(p: EvalPair):
    from plana3r_core.evaluation.floor import gt_floor

    return gt_floor(p.depth[0], p.K[0]) if p.depth[0] is not None else None


def _floor_instances(labels: np.ndarray | None, gt) -> tuple[int, list[int]]:
    """Instances covering >= 5 % of the GT floor's pixels (view 1), and their ids by coverage."""
    if labels is None:
        return 0, []
    lab = labels[gt.mask]
    counts = np.bincount(lab[lab > 0].astype(np.int64))
    ids = [int(i) for i in np.argsort(-counts) if counts[i] >= 0.05 * gt.mask.sum()]
    return len(ids), ids


def _floor_normal_deg(recon, ids: list[int], gt) -> float | None:
    """Angle of the floor instance's normal (marked floor, else the largest on the GT floor) to the GT's."""
    planes = {pl.id: pl for pl in recon.planes}
    pl = next((q for q in recon.planes if getattr(q, "floor", False)), None)
    if pl is None and ids:
        pl = planes.get(ids[0])
    if pl is None:
        return None
    return float(np.degrees(np.arccos(np.clip(abs(pl.normal @ gt.normal), -1, 1))))


def _floor_row(recon, p: EvalPair, gt, options, render_backend) -> dict:
    """Floor numbers of one pair: found / real for both detectors, instances on the GT floor and the floor
    normal's angle, after (this run) and before (the same primitives merged without the floor merge)."""
    from plana3r_core.planes.stage import build_planes
    from plana3r_core.twoview.floor import floor_from_planes

    out: dict = {"gt_floor": gt is not None}
    cue = recon.floor
    out["photos_found"] = cue is not None
    out["photos_real"] = False
    if cue is not None and gt is not None and cue.pixels is not None and len(cue.pixels):
        u = np.clip(np.rint(cue.pixels[:, 0]).astype(int), 0, gt.mask.shape[1] - 1)
        v = np.clip(np.rint(cue.pixels[:, 1]).astype(int), 0, gt.mask.shape[0] - 1)
        out["photos_real"] = bool(gt.mask[v, u].mean() >= 0.5)
    if cue is not None:
        out["photos_height_m"] = float(cue.height_m)
    if gt is not None:
        out["gt_height_m"] = float(gt.height_m)
    pc = floor_from_planes(recon.planes)
    out["planes_found"] = pc is not None
    out["planes_real"] = False
    if pc is not None and gt is not None and recon.views[0].labels is not None:
        on = recon.views[0].labels == pc.plane_id
        out["planes_real"] = bool(on.any() and gt.mask[on].mean() >= 0.5)
    out["fused"] = bool(recon.floor_scale and recon.floor_scale["factor"] != 1.0)
    if gt is not None:
        out["instances_after"], ids = _floor_instances(recon.views[0].labels, gt)
        out["normal_deg_after"] = _floor_normal_deg(recon, ids, gt)
        if cue is not None and options.merge.floor:  # the same primitives without the floor merge
            no_floor = options.model_copy(update={"merge": options.merge.model_copy(update={"floor": False})})
            build_planes(recon, no_floor, backend=render_backend)
            out["instances_before"], ids = _floor_instances(recon.views[0].labels, gt)
            out["normal_deg_before"] = _floor_normal_deg(recon, ids, gt)
        else:
            out["instances_before"], out["normal_deg_before"] = (
                out["instances_after"],
                out["normal_deg_after"],
            )
    return out


def _model_pair(
    model, p: EvalPair, options, render_backend, acc: _Acc, row: dict, kind: str = "true", gt_fl=False,
    gt_room=None,
) -> None:  # fmt: skip
    """One pair through the product pipeline in one mode: pose, depth (both views) and segmentation.
    kind: the intrinsics given (INTRINSICS); gt_fl: view 1's GT floor for the floor rows (False: none);
    gt_room: (GT floor, GT plane labels) of view 1 for the room rows (None: none)."""
    import torch

    from plana3r_core.pipeline import reconstruct

    K, sources = p.K, None
    if kind in ("prior", "matches"):
        K, sources = None, None  # the pipeline takes the prior (inputs.photo.prior_intrinsics), "prior"
    elif kind.startswith("colmap"):  # the alternative prior, marked "prior" so that the focal step may run
        K, sources = [colmap_intrinsics(im) for im in p.images], ["prior"] * len(p.images)
    t0 = time.perf_counter()
    recon = None
    try:
        with torch.inference_mode():
            recon = reconstruct(p.images, K, model, options, render_backend=render_backend,
                                intrinsics_source=sources)  # fmt: skip
    except (RuntimeError, ValueError) as err:  # one broken pair must not end the evaluation
        log.exception("%s: reconstruction failed", p.name)
        row["error"] = f"{type(err).__name__}: {err}"
        acc.failures += 1
    acc.seconds += time.perf_counter() - t0
    # a failed reconstruction counts as the identity pose and an empty depth map (coverage 0)
    T_pred = recon.views[1].T_1_from_k if recon is not None else identity_pose()
    e = relative_pose_error(T_pred, p.T_1_from_2)
    acc.pose.append(e)
    row["pose"] = asdict(e)
    if recon is not None and any(d is not None for d in p.depth):
        acc.scale_ratio.append(_scale_ratio([recon.views[v].depth for v in range(2)], p.depth))
        row["scale_ratio"] = acc.scale_ratio[-1]
    if recon is not None and kind != "true":  # the focal length used against the truth (same pixel grid)
        v = recon.views[0]
        f_rel = (v.K[0, 0] / v.width) / (p.K[0][0, 0] / p.images[0].shape[1])
        acc.focal_error.append(abs(f_rel - 1))
        acc.focal_from_matches += v.extras.get("intrinsics_source") == "matches"
        row["focal"] = {"relative": f_rel, "estimate": v.extras.get("focal_estimate")}
    if recon is not None and recon.scale is not None:
        sc = recon.scale
        row["scale"] = {"source": sc.source, "factor": sc.factor, "network_m": sc.network_scale,
                        "hint_m": sc.hint, "warning": sc.warning}  # fmt: skip
        acc.scale_warnings += sc.warning is not None
        acc.pose_flags += sum(c["contradicted"] for c in sc.pose_checks)
    if recon is not None:  # per view: whether the depth-shape step moved it (null: the step did not run)
        row["depth_shape_applied"] = [(v.extras.get("depth_shape") or {}).get("applied") for v in recon.views]
    if recon is not None and "twoview" in recon.views[1].extras:
        tv = recon.views[1].extras["twoview"]
        row["twoview"] = {
            k: tv[k] for k in ("pose_source", "matches", "inliers", "scale_m", "scale_confidence")
        }
    for v in range(2):
        if p.depth[v] is not None:
            pred = recon.views[v].depth if recon is not None else np.zeros_like(p.depth[v])
            dm = depth_metrics(pred, p.depth[v]).as_dict()
            acc.depth.append(dm)  # NaN metrics of an empty prediction are skipped by nanmean
            if v == 0:
                dm["abs_rel_aligned"] = depth_metrics(pred, p.depth[v], median_scale=True).abs_rel
                acc.depth_view1.append(dm)
            row.setdefault("abs_rel", []).append(dm["abs_rel"])
        if p.labels[v] is not None and recon is not None:
            labels = recon.views[v].labels
            if labels is None:
                raise RuntimeError("the pipeline returned no plane labels (planes module missing?)")
            acc.seg.append(segmentation_metrics(labels.astype(np.int64), p.labels[v]))
    if gt_room is not None and recon is not None:
        from plana3r_core.evaluation.room import floor_numbers, plane_numbers

        row["room"] = {"floor": floor_numbers(recon, gt_room[0]),
                       "planes": plane_numbers(recon, gt_room[1], p.depth[0])}  # fmt: skip
        acc.room.append(row["room"])
    if acc.gravity is not None and recon is not None:
        from plana3r_core.evaluation.gravity import gravity_row

        if (g := gravity_row(recon, p)) is not None:
            row["gravity"] = g
            acc.gravity.append(g)
    if gt_fl is not False and recon is not None and p.depth[0] is not None:  # last: it re-merges the planes
        row["floor"] = _floor_row(recon, p, gt_fl, options, render_backend)
        acc.floor.append(row["floor"])


def _baselines(p: EvalPair, acc: dict[str, _Acc], row: dict) -> None:
    e = relative_pose_error(identity_pose(), p.T_1_from_2)
    acc[TRIVIAL].pose.append(e)
    t0 = time.perf_counter()
    c = sift_essential_pose(p.images[0], p.images[1], p.K[0], p.K[1])
    acc[CLASSICAL].seconds += time.perf_counter() - t0
    if c.T_1_from_2 is None:
        acc[CLASSICAL].failures += 1
        e = PoseErrors(_rot_angle_deg(p.T_1_from_2), float("nan"), 90.0)
    else:
        e = relative_pose_error(c.T_1_from_2, p.T_1_from_2)
    acc[CLASSICAL].pose.append(e)
    row["sift_pose"] = asdict(e) | {"matches": c.matches, "inliers": c.inliers}


def _constant_depth_baseline(
    a: _Acc, gt_sub: list[np.ndarray], gt_first: list[bool], gt_labels: list[np.ndarray]
) -> None:
    if gt_sub:
        value = float(np.median(np.concatenate(gt_sub)))
        scored = [(depth_metrics(constant_depth(g.shape, value), g).as_dict(), f)
                  for g, f in zip(gt_sub, gt_first, strict=True) if g.size]  # fmt: skip
        a.depth = [d for d, _ in scored]
        a.depth_view1 = [d for d, first in scored if first]
        a.constant_depth_m = value
    for g in gt_labels:
        a.seg.append(segmentation_metrics(np.ones_like(g, dtype=np.int64), g))


def format_table(result: dict) -> str:
    """A markdown table of one pair set's summary."""
    f = _fmt
    columns = [
        "method",
        "AbsRel",
        "δ<1.25",
        "RMSE (m)",
        "coverage",
        "scale ratio (median)",
        "rot. median (°)",
        "rot. mean (°)",
        "transl. median (m)",
        "transl. angle median (°)",
        "RI",
        "VOI",
        "SC",
        "failures",
        "s/pair",
    ]
    rows = []
    for name, m in result["methods"].items():
        d, p, s = m.get("depth", {}), m.get("pose", {}), m.get("segmentation", {})
        rows.append(
            [
                name,
                f(d.get("abs_rel")),
                f(d.get("delta1")),
                f(d.get("rmse")),
                f(d.get("coverage"), 2),
                f(d.get("scale_ratio_median")),
                f(p.get("rotation_median_deg"), 2),
                f(p.get("rotation_mean_deg"), 2),
                f(p.get("translation_median_m")),
                f(p.get("translation_angle_median_deg"), 1),
                f(s.get("RI")),
                f(s.get("VOI")),
                f(s.get("SC")),
                m["failures"],
                f(m["seconds_per_pair"], 2),
            ]
        )
    return _markdown(f"**{result['name']}** — {result['description']}", columns, rows)


def format_floor_table(result: dict) -> str:
    """The floor table of docs/quality.md (plana3r eval --floor-prior)."""
    f = _fmt
    columns = [
        "method",
        "pairs with GT depth",
        "GT floor",
        "floor found (photos)",
        "real",
        "floor found (planes)",
        "real",
        "fused",
        "scale ratio median",
        "within 15 %",
        "metric transl. error median (m)",
        "view-1 AbsRel",
        "floor instances before → after",
        "floor normal error before → after (°)",
    ]
    rows = []
    for name, m in result["methods"].items():
        fl = m.get("floor")
        if fl is None:
            continue
        p, d = m.get("pose", {}), m.get("depth_view1", {})
        rows.append(
            [
                name,
                fl["pairs"],
                fl["gt_floor"],
                fl["photos_found"],
                fl["photos_real"],
                fl["planes_found"],
                fl["planes_real"],
                fl["fused"],
                f(m.get("depth", {}).get("scale_ratio_median")),
                f(m.get("scale_within_15"), 2),
                f(p.get("translation_median_m")),
                f(d.get("abs_rel")),
                f"{f(fl['instances_before'], 1)} → {f(fl['instances_after'], 1)}",
                f"{f(fl['normal_deg_before'], 1)} → {f(fl['normal_deg_after'], 1)}",
            ]
        )
    return _markdown(f"**{result['name']}** ({result['pairs']} pairs)", columns, rows)


def format_room_table(result: dict) -> str:
    """The room table (plana3r eval --snap): view 1's planes against the true planes, the floor, depth."""
    f = _fmt
    columns = [
        "method", "view-1 AbsRel", "view-1 AbsRel median-scaled", "RI", "VOI", "SC",
        "plane recall @0.1 / 0.3 / 0.6 m", "same, median-scaled", "floor found", "real", "GT floor",
        "instances on the GT floor (median)", "floor normal error median (°)", "gravity error median (°)",
    ]  # fmt: skip
    rows = []
    for name, m in result["methods"].items():
        r = m.get("room")
        if r is None:
            continue
        d = m.get("depth_view1", {})

        def rec(key: str, r=r) -> str:
            v = r.get(key)
            return " / ".join(f(v[i], 2) for i in (2, 6, 12)) if v else "—"

        rows.append([
            name, f(d.get("abs_rel")), f(d.get("abs_rel_aligned")), f(r["RI"]), f(r["VOI"]), f(r["SC"]),
            rec("plane_recall"), rec("plane_recall_scaled"), r["floor_found"], r["floor_real"], r["gt_floor"],
            f(r["instances"], 1), f(r["normal_deg"], 1), f(r["gravity_deg"], 1),
        ])  # fmt: skip
    return _markdown(f"**{result['name']}** room ({result['pairs']} pairs)", columns, rows)


def format_focal_table(result: dict) -> str:
    """The focal-length table of docs/quality.md (rows with --intrinsics): pose and the focal length used."""
    f = _fmt
    columns = [
        "method",
        "rot. median (°)",
        "transl. direction median (°)",
        "focal error median",
        "focal error mean",
        "focal within 10 %",
        "focal from the matches",
        "failures",
        "s/pair",
    ]
    rows = []
    for name, m in result["methods"].items():
        p, fo = m.get("pose", {}), m.get("focal")
        if fo:
            focal = [
                f(fo["error_median"]),
                f(fo["error_mean"]),
                f(fo["within_10pct"], 2),
                f"{fo['from_matches']}/{fo['pairs']}",
            ]
        else:
            focal = ["0", "0", "1.00", "—"] if name.endswith("[K=true]") else ["—"] * 4
        rows.append(
            [
                name,
                f(p.get("rotation_median_deg"), 2),
                f(p.get("translation_angle_median_deg"), 1),
                *focal,
                m["failures"],
                f(m["seconds_per_pair"], 2),
            ]
        )
    return _markdown(f"**{result['name']}** ({result['pairs']} pairs)", columns, rows)


def format_hint_table(result: dict) -> str:
    """The known-scale rows: how many pairs had the hint, warnings, contradicted device poses."""
    rows = [
        [n, m["scale_hint"]["missing"], m["scale_hint"]["warnings"], m["scale_hint"]["pose_flags"]]
        for n, m in result["methods"].items()
        if "scale_hint" in m
    ]
    if not rows:
        return ""
    columns = ["method", "pairs without the hint", "scale warnings", "device poses flagged"]
    return _markdown(f"**{result['name']}** scale hints", columns, rows)


def format_pose_table(result: dict) -> str:
    """The two-view table of docs/quality.md: pose, metric translation, view-1 depth, time per pair."""
    f = _fmt
    columns = [
        "method",
        "rot. median (°)",
        "transl. direction median (°)",
        "metric transl. error median (m)",
        "view-1 AbsRel",
        "view-1 AbsRel median-aligned",
        "view-1 δ<1.25",
        "failures",
        "s/pair",
    ]
    rows = []
    for name, m in result["methods"].items():
        p, d = m.get("pose", {}), m.get("depth_view1", {})
        rows.append(
            [
                name,
                f(p.get("rotation_median_deg"), 2),
                f(p.get("translation_angle_median_deg"), 1),
                f(p.get("translation_median_m")),
                f(d.get("abs_rel")),
                f(d.get("abs_rel_aligned")),
                f(d.get("delta1")),
                m["failures"],
                f(m["seconds_per_pair"], 2),
            ]
        )
    return _markdown(f"**{result['name']}** ({result['pairs']} pairs)", columns, rows)
