"""The room rows of `plana3r eval --snap off,on`: planes and the floor of view 1 against the true depth.

Per pair (view 1), from the reconstruction and the pair's true depth:

* **planes**: RI, VOI, SC over the pixels of the ground-truth planes (`metrics.segmentation`), and plane
  recall by depth at 0–0.6 m (`metrics.plane_recall.plane_recall_depth`: IoU > 0.5 and the mean depth error
  of the plane's pixels under the threshold; predicted depth = the plane depth of each labelled pixel, the
  rendered depth elsewhere; also with the prediction median-scaled to the truth).  Ground-truth planes:
  `evaluation.gt_planes` (a multi-plane RANSAC on the true depth);
* **floor**: the true floor (`evaluation.floor.gt_floor`), the plane instances covering >= 5 % of it, the
  floor instance's normal error (the instance of kind floor, else the largest one on the true floor), and
  whether the floor the room stage found (kind floor) is the real one (>= half of its view-1 pixels on it).
"""

from __future__ import annotations

import numpy as np

from plana3r_core.metrics.plane_recall import DEPTH_THRESHOLDS_INDOOR, labels_to_planetr, plane_recall_depth
from plana3r_core.metrics.segmentation import segmentation_metrics

MIN_FLOOR_SHARE = 0.05  # an instance "on the true floor" covers at least this share of its pixels


def floor_instances(labels: np.ndarray | None, mask: np.ndarray) -> list[int]:
    """Instance ids covering >= MIN_FLOOR_SHARE of the true floor's pixels, by coverage."""
    if labels is None or not mask.any():
        return []
    lab = labels[mask]
    counts = np.bincount(lab[lab > 0].astype(np.int64))
    return [int(i) for i in np.argsort(-counts) if counts[i] >= MIN_FLOOR_SHARE * mask.sum()]


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(float(np.asarray(a) @ np.asarray(b))), -1.0, 1.0))))


def floor_numbers(recon, gt) -> dict:
    """The floor part of a room row (gt: evaluation.floor.GtFloor of view 1, or None)."""
    labels = recon.views[0].labels
    floor = next((p for p in recon.planes if p.kind == "floor"), None)
    out: dict = {"gt_floor": gt is not None, "found": floor is not None, "real": False}
    if floor is not None and gravity_height(recon) is not None:
        out["height_m"] = gravity_height(recon)
    if gt is None:
        return out
    out["gt_height_m"] = float(gt.height_m)
    ids = floor_instances(labels, gt.mask)
    out["instances"] = len(ids)
    if floor is not None and labels is not None:
        on = labels == floor.id
        out["real"] = bool(on.any() and gt.mask[on].mean() >= 0.5)
    pl = floor if floor is not None else next((p for p in recon.planes if ids and p.id == ids[0]), None)
    out["normal_deg"] = None if pl is None else _angle_deg(pl.normal, gt.normal)
    g = recon.gravity
    if g is not None:
        out["gravity_deg"] = _angle_deg(g.up, gt.normal)
    return out


def gravity_height(recon) -> float | None:
    g = recon.gravity
    return None if g is None or g.floor_height_m is None else float(g.floor_height_m)


def plane_numbers(recon, gt_labels: np.ndarray, gt_depth: np.ndarray) -> dict:
    """RI / VOI / SC over the true planes' pixels and plane recall by depth of view 1."""
    v = recon.views[0]
    if v.labels is None or not (gt_labels > 0).any():
        return {}
    pred = v.labels.astype(np.int64)
    out = segmentation_metrics(pred, gt_labels)
    pred_depth = np.where(pred > 0, v.plane_depth, v.depth) if v.plane_depth is not None else v.depth
    gt_seg, _, gt_np = labels_to_planetr(gt_labels)
    pr_seg, ids, pr_np = labels_to_planetr(pred)
    # the benchmark's convention: one non-planar label (20 or more) on both sides
    non_planar = max(gt_np, pr_np)
    gt_seg[gt_seg == gt_np] = non_planar
    pr_seg[pr_seg == pr_np] = non_planar
    gd = np.nan_to_num(np.asarray(gt_depth, np.float64), nan=0.0)
    rec = plane_recall_depth(pr_seg, gt_seg, np.nan_to_num(pred_depth.astype(np.float64)), gd, len(ids),
                             non_planar=non_planar)  # fmt: skip
    out["plane_recall"] = rec.plane_recall.tolist()
    out["pixel_recall"] = rec.pixel_recall.tolist()
    out["gt_planes"] = int(rec.counts[0, 1])
    ok = (gd > 1e-3) & (pred_depth > 0)
    if ok.any():  # the same with the prediction scaled by the median ratio (the network's scale error out)
        s = float(np.median(gd[ok] / pred_depth[ok]))
        scaled = np.nan_to_num(pred_depth.astype(np.float64)) * s
        rec = plane_recall_depth(pr_seg, gt_seg, scaled, gd, len(ids), non_planar=non_planar)
        out["plane_recall_scaled"] = rec.plane_recall.tolist()
    return out


def gt_plane_labels(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """True plane labels of a view (0 = none), full resolution: `evaluation.gt_planes.gt_planes` (multi-plane
    RANSAC with region growing on the true depth, its named parameters)."""
    from plana3r_core.evaluation.gt_planes import gt_planes

    return gt_planes(depth, K).labels.astype(np.int64)


def summarise(rows: list[dict]) -> dict:
    """Over the pairs of one row: medians and sums of the floor numbers, means of the plane numbers."""

    def vals(key: str, src: str) -> list:
        return [r[src][key] for r in rows if r.get(src) and r[src].get(key) is not None]

    def med(key: str, src: str = "floor") -> float:
        v = vals(key, src)
        return float(np.median(v)) if v else float("nan")

    out: dict = {"pairs": len(rows)}
    fl = [r["floor"] for r in rows if r.get("floor")]
    out["gt_floor"] = sum(f["gt_floor"] for f in fl)
    out["floor_found"] = sum(f["found"] for f in fl)
    out["floor_real"] = sum(f["real"] for f in fl)
    for key in ("instances", "normal_deg", "gravity_deg"):
        out[key] = med(key)
    pl = [r["planes"] for r in rows if r.get("planes")]
    for key in ("RI", "VOI", "SC"):
        out[key] = float(np.mean([p[key] for p in pl])) if pl else float("nan")
    for key in ("plane_recall", "pixel_recall", "plane_recall_scaled"):
        v = [p[key] for p in pl if key in p]
        if v:
            out[key] = np.mean(v, 0).tolist()
    out["planes_views"] = len(pl)
    out["thresholds_m"] = DEPTH_THRESHOLDS_INDOOR.tolist()
    return out
