"""The plane stage of the pipeline: merge primitives into instances, then segment every view.

    recon = build_planes(recon, options, progress)

fills `recon.planes` (merge.PlaneInstance, ids 1..M), `recon.primitive_plane`, `recon.plane_primitives`
and, per view, `labels` (uint16), `plane_depth`, `plane_normal`; each plane's `pixel_counts` gets one
entry per view.  Progress is reported as progress("merge", f) and progress("segment", f), f in [0, 1].
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable

import numpy as np

from plana3r_core.merge import MergeResult, merge_primitives
from plana3r_core.options import ReconstructOptions
from plana3r_core.reconstruction import Reconstruction, ViewResult
from plana3r_core.segment import render_prim_ids, segment_view

log = logging.getLogger(__name__)

Progress = Callable[[str, float], None]

# Renderer backend for the id renders: None = the compiled op.  PLANA3R_RENDER_BACKEND=reference forces the
# PyTorch reference (tests, machines without a compiler).
BACKEND_ENV = "PLANA3R_RENDER_BACKEND"


def _backend(explicit: str | None) -> str | None:
    value = explicit or os.environ.get(BACKEND_ENV) or None
    if value not in (None, "compiled", "reference"):
        raise ValueError(f"{BACKEND_ENV} must be 'compiled' or 'reference', got {value!r}")
    return value


def build_planes(
    recon: Reconstruction, options: ReconstructOptions, progress: Progress | None = None, *,
    backend: str | None = None,
) -> Reconstruction:  # fmt: skip
    """Merge `recon.primitives` (frame 0) into plane instances and segment every view (in place; returned)."""
    report = progress or (lambda stage, fraction: None)
    if recon.primitives.frame != 0:
        raise ValueError(f"primitives must be in camera 1's frame (frame 0), not {recon.primitives.frame}")
    backend = _backend(backend)

    t0 = time.perf_counter()
    report("merge", 0.0)
    merged = merge_primitives(recon.primitives, options.merge)
    recon.planes = merged.planes
    recon.primitive_plane = merged.primitive_plane
    recon.plane_primitives = merged.flattened
    report("merge", 1.0)
    t1 = time.perf_counter()

    report("segment", 0.0)
    n = len(recon.views)
    for k, view in enumerate(recon.views):
        prim_id = None
        if backend is None:
            prim_id = _compiled_or_reference(merged, view)
        seg = segment_view(view, merged, options.min_mask_px, backend=backend, prim_id=prim_id)
        view.labels, view.plane_depth, view.plane_normal = seg.labels, seg.depth, seg.normal
        for plane in merged.planes:
            plane.pixel_counts[view.index] = seg.pixel_counts.get(plane.id, 0)
        report("segment", (k + 1) / max(n, 1))
    t2 = time.perf_counter()
    recon.timings_ms["merge"] = (t1 - t0) * 1e3
    recon.timings_ms["segment"] = (t2 - t1) * 1e3
    log.info(
        "planes: %d primitives -> %d instances (%.0f ms merge, %.0f ms segment)",
        len(recon.primitives), len(merged.planes), (t1 - t0) * 1e3, (t2 - t1) * 1e3,
    )  # fmt: skip
    return recon


def _compiled_or_reference(merged: MergeResult, view: ViewResult) -> np.ndarray:
    """Render ids with the compiled op; if the native extension cannot be loaded here, say so and use the
    reference renderer (a worker checks the extension at start-up, so this only happens in development)."""
    T_k_from_1 = np.linalg.inv(np.asarray(view.T_1_from_k, np.float64))
    K = np.asarray(view.K, np.float64)
    try:
        return render_prim_ids(merged, K, T_k_from_1, view.height, view.width, None)
    except Exception as exc:
        if not (isinstance(exc, ImportError) or type(exc).__name__ == "ExtensionBuildError"):
            raise
        log.warning("compiled renderer unavailable (%s); using the reference renderer", exc)
        return render_prim_ids(merged, K, T_k_from_1, view.height, view.width, "reference")
