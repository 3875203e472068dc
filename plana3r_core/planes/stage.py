"""The plane stage of the pipeline: merge primitives into instances, then segment every view.

    recon = build_planes(recon, options, progress)

fills `recon.planes` (merge.PlaneInstance, ids 1..M), `recon.primitive_plane`, `recon.plane_primitives`
and, per view, `labels` (uint16), `plane_depth`, `plane_normal`; each plane's `pixel_counts` gets one
entry per view.  Progress is reported as progress("merge", f) and progress("segment", f), f in [0, 1].
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from plana3r_core.options import ReconstructOptions
from plana3r_core.planes.merge import floor_members, merge_primitives
from plana3r_core.planes.segment import segment_view
from plana3r_core.reconstruction import Reconstruction

log = logging.getLogger(__name__)

Progress = Callable[[str, float], None]


def _decided(recon: Reconstruction):
    """The scene's gravity when the photos decided it (None: no gravity step, or source "none")."""
    g = recon.gravity
    return None if g is None or g.source == "none" else g


def _floor_along_gravity(recon: Reconstruction, options: ReconstructOptions, merged):
    """One floor instance along gravity (room.kinds.find_floor: the lowest large horizontal plane that some
    view shows): with `merge.floor`, when the primitives on its plane are spread over several instances (or
    some are in none), the primitives merged again with that floor in place of the photos'; returns the new
    merge, or None when nothing changes (the floor instance, if any, is marked `floor`)."""
    from plana3r_core.room.kinds import find_floor

    fl = find_floor(merged.planes, recon.gravity)
    if fl is None or not options.merge.floor:
        return None
    on = floor_members(recon.primitives, np.asarray(fl.normal, np.float64), float(fl.offset))
    ids = np.unique(merged.primitive_plane[on])
    if len(ids) > 1 or (ids == 0).any():  # the floor in pieces (or pieces left out): merge them into one
        return merge_primitives(recon.primitives, options.merge, on)
    for p in merged.planes:
        p.floor = p.id == fl.id
    return None


def _segment(recon: Reconstruction, merged, options: ReconstructOptions, backend, report) -> None:
    n = len(recon.views)
    for k, view in enumerate(recon.views):
        seg = segment_view(view, merged, options.min_mask_px, backend=backend)
        view.labels, view.plane_depth, view.plane_normal = seg.labels, seg.depth, seg.normal
        for plane in merged.planes:
            plane.pixel_counts[view.index] = seg.pixel_counts.get(plane.id, 0)
        report("segment", (k + 1) / max(n, 1))


def build_planes(
    recon: Reconstruction, options: ReconstructOptions, progress: Progress | None = None, *,
    backend: str | None = None,
) -> Reconstruction:  # fmt: skip
    """Merge `recon.primitives` (frame 0) into plane instances, segment every view and give each plane its
    kind along the scene's gravity (room.kinds; in place; returned).  With a decided gravity, a floor in
    pieces is merged into one instance and the views are segmented again.

    `backend` is the renderer backend of the id renders, as `plana3r_core.pipeline.reconstruct`'s
    `render_backend`: None = the compiled op (a loud error if it cannot be built, never a silent slow
    fallback), "reference" = the PyTorch reference.
    """
    from plana3r_core.room.kinds import assign_kinds

    report = progress or (lambda stage, fraction: None)
    if recon.primitives.frame != 0:
        raise ValueError(f"primitives must be in camera 1's frame (frame 0), not {recon.primitives.frame}")

    t0 = time.perf_counter()
    report("merge", 0.0)
    floor = None
    if recon.floor is not None and options.merge.floor:  # the floor found in the photos: one instance
        floor = floor_members(recon.primitives, recon.floor.normal, recon.floor.height_m)
    merged = merge_primitives(recon.primitives, options.merge, floor)
    report("merge", 1.0)
    t1 = time.perf_counter()
    report("segment", 0.0)
    _segment(recon, merged, options, backend, report)
    t2 = time.perf_counter()
    gravity = _decided(recon)
    if gravity is not None:
        again = _floor_along_gravity(recon, options, merged)
        if again is not None:  # the floor's pieces as one instance: segment again
            merged = again
            t3 = time.perf_counter()
            _segment(recon, merged, options, backend, report)
            t1, t2 = t1 + (t3 - t2), time.perf_counter()
    assign_kinds(merged.planes, gravity)
    if recon.floor is not None:
        recon.floor.plane_id = next((p.id for p in merged.planes if p.floor), None)
    recon.planes = merged.planes
    recon.primitive_plane = merged.primitive_plane
    recon.plane_primitives = merged.flattened
    recon.timings_ms["merge"] = (t1 - t0) * 1e3
    recon.timings_ms["segment"] = (t2 - t1) * 1e3
    log.info(
        "planes: %d primitives -> %d instances (%.0f ms merge, %.0f ms segment)",
        len(recon.primitives), len(merged.planes), (t1 - t0) * 1e3, (t2 - t1) * 1e3,
    )  # fmt: skip
    return recon
