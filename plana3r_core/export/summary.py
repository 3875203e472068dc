"""result.json: the JSON summary of a reconstruction (schema: plana3r_core.export.result_schema)."""

from __future__ import annotations

import numpy as np
import torch

from plana3r_core.export.result_schema import (
    BundleSummary,
    Counts,
    DepthShapeSummary,
    ExportFrameSummary,
    FloorFusionSummary,
    FloorSummary,
    FocalEstimateSummary,
    GravitySummary,
    LayoutSummary,
    LayoutWallSummary,
    PlaneDimensionsSummary,
    PlaneSummary,
    ResultSummary,
    ScaleSummary,
    SkippedOutput,
    TwoViewSummary,
    ViewSummary,
)
from plana3r_core.geometry import rotmat_to_quat
from plana3r_core.reconstruction import Reconstruction
from plana3r_core.room import layout as room_layout


def _matrix(a: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(a, np.float64)]


def build_summary(recon: Reconstruction, frame=None) -> ResultSummary:
    """result.json of `recon` (camera 1's frame); `frame` (export/frame.py's ExportFrame): the world the 3D
    files were written in, recorded as `export_frame`."""
    views = []
    for v in recon.views:
        T = np.asarray(v.T_1_from_k, np.float64)
        q = rotmat_to_quat(torch.as_tensor(T[:3, :3])).tolist()
        n_planes = 0
        if v.labels is not None and v.labels.size:  # distinct non-zero labels, by bincount
            n_planes = int(np.count_nonzero(np.bincount(np.asarray(v.labels).ravel())[1:]))
        views.append(
            ViewSummary(
                index=v.index,
                width=v.width,
                height=v.height,
                K=_matrix(v.K),
                intrinsics_source=v.extras.get("intrinsics_source", "given"),
                T_1_from_k=_matrix(T),
                quaternion_wxyz=q,
                translation_m=[float(x) for x in T[:3, 3]],
                num_primitives=int(v.num_primitives),
                num_planes=n_planes,
                twoview=TwoViewSummary(**v.extras["twoview"]) if "twoview" in v.extras else None,
                reprojection_error_px=v.extras.get("reprojection_error_px"),
                track_count=v.extras.get("track_count"),
                focal_estimate=FocalEstimateSummary(**v.extras["focal_estimate"])
                if "focal_estimate" in v.extras
                else None,
                depth_shape=DepthShapeSummary(**v.extras["depth_shape"])
                if "depth_shape" in v.extras
                else None,
            )
        )
    dims = room_layout.plane_dimensions(recon)
    confidence, scale_source = room_layout.scale_confidence(recon)
    dims_frame = "gravity" if recon.gravity is not None else "camera-upright"
    planes = [
        PlaneSummary(
            id=p.id,
            normal=[float(x) for x in p.normal],
            offset=float(p.offset),
            area_m2=float(p.area_m2),
            colour=list(p.colour),
            centroid=[float(x) for x in p.centroid],
            boundary=[[round(float(x), 6) for x in pt] for pt in p.boundary],
            num_primitives=len(p.members),
            pixel_count={str(v.index): int(p.pixel_counts.get(v.index, 0)) for v in recon.views},
            floor=bool(getattr(p, "floor", False)),
            dimensions=PlaneDimensionsSummary(
                **vars(dims[p.id]), frame=dims_frame, confidence=confidence, scale_source=scale_source
            ),
            kind=getattr(p, "kind", "other"),
        )
        for p in recon.planes
    ]
    assigned = int(np.count_nonzero(recon.primitive_plane)) if recon.primitive_plane is not None else 0
    counts = Counts(
        views=len(views), primitives=len(recon.primitives), primitives_assigned=assigned, planes=len(planes)
    )
    timings = {k: round(float(v), 3) for k, v in recon.timings_ms.items()}
    fl = recon.floor
    floor = None if fl is None else FloorSummary(
        plane=fl.plane_id, camera_height_m=float(fl.height_m), normal=[float(x) for x in fl.normal],
        confidence=float(fl.confidence), support=int(fl.support),
    )  # fmt: skip
    bundle = BundleSummary(**recon.bundle) if recon.bundle is not None else None
    return ResultSummary(
        model=recon.model, views=views, planes=planes, counts=counts, timings_ms=timings, bundle=bundle,
        floor=floor, gravity=_gravity(recon), export_frame=None if frame is None else _export_frame(frame),
        **_scale_fields(recon), **_layout_fields(recon),
    )  # fmt: skip


def _export_frame(frame) -> ExportFrameSummary:
    return ExportFrameSummary(
        frame=frame.name, label=frame.label, world_from_camera1=_matrix(frame.world_from_1),
        gravity_source=frame.gravity.source, note=frame.describe(),
    )  # fmt: skip


def _gravity(recon: Reconstruction) -> GravitySummary | None:
    g = recon.gravity
    if g is None:
        return None
    return GravitySummary(
        up=[float(x) for x in g.up], axes=[[float(x) for x in a] for a in g.axes], source=g.source,
        confidence=float(g.confidence), n_segments=int(g.n_segments), reason=g.reason,
        floor_height_m=None if g.floor_height_m is None else float(g.floor_height_m),
        T_world_from_1=_matrix(g.T_world_from_1),
    )  # fmt: skip


def _layout_fields(recon: Reconstruction) -> dict:
    """`layout`, `layout_warning` (the floor plan, when it was made) and `skipped_outputs`."""
    out: dict = {"skipped_outputs": [SkippedOutput(**s) for s in recon.skipped_outputs]}
    plan = recon.layout
    if plan is None:
        return out
    walls = [LayoutWallSummary(id=w.id, length_m=round(w.length_m, 4), height_m=round(w.height_m, 4),
                               closed=w.closed, plane_ids=list(w.plane_ids)) for w in plan.walls]  # fmt: skip
    area = plan.enclosed_area_m2
    out["layout"] = LayoutSummary(
        walls=walls, floor_area_m2=round(plan.floor_area_m2, 4), floor_seen_m2=round(plan.floor_seen_m2, 4),
        enclosed_area_m2=None if area is None else round(area, 4), corners=len(plan.corners),
        confidence=plan.confidence, scale_source=plan.scale_source, gravity_source=plan.gravity_source,
    )  # fmt: skip
    out["layout_warning"] = plan.warning
    return out


def _scale_fields(recon: Reconstruction) -> dict:
    """`scale_source`, `scale`, `scale_warning`: a user's hint (scaling.SceneScale), else the floor fusion
    (options.floor_prior), else the network's scale."""
    sc, fusion = recon.scale, recon.floor_scale
    if sc is None and fusion is None:
        return {}
    scale = sc.summary() if sc is not None else {"factor": 1.0}
    source = sc.source if sc is not None else "network"
    if fusion is not None:
        scale["floor_fusion"] = FloorFusionSummary(**fusion)
        if source == "network" and fusion["factor"] != 1.0:
            source, scale["factor"] = "network+floor", fusion["factor"]
    return {"scale_source": source, "scale": ScaleSummary(**scale),
            "scale_warning": sc.warning if sc is not None else None}  # fmt: skip


def summary_json(recon: Reconstruction, frame=None) -> bytes:
    return build_summary(recon, frame).model_dump_json(indent=2).encode()
