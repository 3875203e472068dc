"""What `pipeline.reconstruct` returns: per-view results at the uploaded resolution, plus the scene."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plana3r_core.primitives import Primitives


@dataclass
class ViewResult:
    """One input view, at the resolution it was uploaded in."""

    index: int  # 0-based
    width: int
    height: int
    K: np.ndarray  # [3, 3] intrinsics used, in uploaded pixels (given, or predicted by a FoV model)
    T_1_from_k: np.ndarray  # [4, 4] camera-k -> camera-1, metres
    image: np.ndarray  # [H, W, 3] uint8 RGB as uploaded
    depth: np.ndarray  # [H, W] float32 rendered z-depth (metres, 0 = nothing rendered)
    normal: np.ndarray  # [H, W, 3] float32 camera-frame unit normals (0 where nothing rendered)
    alpha: np.ndarray  # [H, W] float32 rendered coverage
    num_primitives: int = 0  # primitives predicted from this view
    labels: np.ndarray | None = None  # [H, W] uint16 plane-instance ids (0 = non-planar), from segmentation
    plane_depth: np.ndarray | None = None  # [H, W] float32 z-depth from the refitted planes (0 = none)
    plane_normal: np.ndarray | None = None  # [H, W, 3] float32 camera-k normals of those planes (0 = none)
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class Reconstruction:
    """The scene in view 1's camera frame (OpenCV axes, metres)."""

    model: str
    views: list[ViewResult]
    primitives: Primitives  # all selected primitives, frame 0
    planes: list[Any] = field(default_factory=list)  # plane instances (planes.merge.PlaneInstance)
    primitive_plane: np.ndarray | None = None  # [P] int64 instance id per primitive (0 = none)
    plane_primitives: Primitives | None = None  # `primitives` snapped onto their instance planes (merge)
    timings_ms: dict[str, float] = field(default_factory=dict)
    bundle: dict[str, Any] | None = None  # N > 2: the N-view step's report (twoview.bundle, summary())
    floor: Any = (
        None  # twoview.floor.FloorCue from the photos (final scale; plane_id set by the planes stage)
    )
    floor_scale: dict | None = None  # the floor fusion's numbers (options.floor_prior); None: not run
    scale: Any = None  # scaling.SceneScale: where the metric scale came from (None: the network's)
    gravity: Any = None  # room.frame.Gravity of the scene (None: the room stage did not run)
    layout: Any = None  # room.layout.Layout (the floor plan), when the "floorplan" output was made
    skipped_outputs: list[dict] = field(default_factory=list)  # {"output", "reason"}: asked for, not made
