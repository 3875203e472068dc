"""Typed options of one reconstruction job (shared by the pipeline, the CLI and the service's `options`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Output = Literal[
    "glb", "glb_textured", "ply", "views", "json", "colmap", "nerfstudio", "pointcloud", "usdz", "floorplan"
]
PoseMode = Literal["auto", "network", "matches"]
DepthShapeMode = Literal["hint", "always", "off"]
Frame = Literal["camera", "gravity"]


class MergeOptions(BaseModel):
    """Thresholds of the two-pass plane merge (published defaults)."""

    model_config = ConfigDict(extra="forbid")

    normal_angle_deg: float = Field(25.0, gt=0, le=90, description="coarse pass: max normal angle")
    distance_m: float = Field(0.1, gt=0, le=2.0, description="coarse pass: max point-to-plane distance")
    fine_normal_angle_deg: float = Field(15.0, gt=0, le=90, description="fine pass: max normal angle")
    fine_distance_m: float = Field(0.05, gt=0, le=2.0, description="fine pass: max point-to-plane distance")
    distance_rel: float = Field(
        0.0,
        ge=0,
        le=1.0,
        description="coarse pass: with > 0, the distance threshold is max(distance_m, distance_rel x the "
        "centres' distance from camera 1) (depth errors grow with depth); 0: distance_m alone",
    )
    fine_distance_rel: float = Field(
        0.0, ge=0, le=1.0, description="fine pass: the same relative threshold beside fine_distance_m"
    )
    min_area_m2: float = Field(0.01, ge=0, description="instances smaller than this are dropped")
    floor: bool = Field(
        True,
        description="the primitives on the floor found in the photos merge into one instance "
        "(docs/planes.md)",
    )


class SnapOptions(BaseModel):
    """Primitives snapped to the room's axes from gravity (plana3r_core.room.snap, docs/planes.md)."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(
        False,
        description="a primitive whose normal lies within angle_deg of a room axis (up, or a horizontal "
        "axis) takes that axis, turned about its centre; the others keep their normals",
    )
    angle_deg: float = Field(20.0, gt=0, le=40, description="the snapping tolerance (degrees)")


# Bounds of a scale hint (docs/api.md "Known scale"): values outside are refused with a 422 naming the field.
BASELINE_RANGE_M = (0.001, 100.0)  # a camera step between 1 mm and 100 m
DISTANCE_RANGE_M = (0.01, 100.0)  # a measured length between 1 cm and 100 m
MIN_POINT_SEPARATION_PX = 5.0  # the two known-distance pixels at least this far apart (uploaded pixels)
MAX_POSE_TRANSLATION_M = 1000.0  # |camera centre| of a device pose
RIGID_TOLERANCE = 1e-3  # max |R^T R - I| entry and |det R - 1| of a device pose's rotation
POSE_CONVENTIONS = ("opencv", "arkit")
PoseConvention = Literal["opencv", "arkit"]
Point2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Row4 = Annotated[list[float], Field(min_length=4, max_length=4)]
Matrix4 = Annotated[list[Row4], Field(min_length=4, max_length=4)]


def describe_errors(exc) -> str:
    """A pydantic ValidationError of the options as one line: `field.path: message; ...` (the CLI's and the
    API's wording)."""
    return "; ".join(
        f"{'.'.join(str(p) for p in e['loc'])}: {e['msg'].removeprefix('Value error, ')}"
        for e in exc.errors()
    )


class ScaleHintError(ValueError):
    """A scale hint that does not fit the uploaded views; `field`: its path (scale.known_distance.p)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def _finite_in(value: float, lo: float, hi: float, what: str) -> float:
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value}")
    if value <= 0:
        raise ValueError(f"{what} must be > 0, got {value}")
    if not lo <= value <= hi:
        raise ValueError(f"{what} = {value} m is outside the accepted range [{lo}, {hi}] m")
    return float(value)


class KnownDistance(BaseModel):
    """Two pixels of one view and the metric distance between the 3D points seen there."""

    model_config = ConfigDict(extra="forbid")

    view: int = Field(0, ge=0, description="0-based view index (as result.json's views[k].index)")
    p: Point2 = Field(description="first pixel [x, y] in uploaded pixels (pixel centres at integers)")
    q: Point2 = Field(description="second pixel [x, y] in uploaded pixels")
    distance_m: float = Field(description=f"metres between the two 3D points, in {list(DISTANCE_RANGE_M)}")

    @field_validator("p", "q")
    @classmethod
    def _finite_px(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"pixel coordinates must be finite, got {v}")
        return v

    @field_validator("distance_m")
    @classmethod
    def _distance(cls, v: float) -> float:
        return _finite_in(v, *DISTANCE_RANGE_M, "distance_m")

    @model_validator(mode="after")
    def _apart(self) -> KnownDistance:
        d = math.dist(self.p, self.q)
        if d < MIN_POINT_SEPARATION_PX:
            raise ValueError(
                f"p and q are {d:.1f} px apart; mark two points at least {MIN_POINT_SEPARATION_PX:g} px apart"
            )
        return self


def rigid_error(T: np.ndarray) -> str | None:
    """Why a 4x4 matrix is not a rigid camera-to-world transform in metres (None: it is)."""
    T = np.asarray(T, np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return "must be a finite 4x4 matrix"
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6:
        return f"last row must be [0, 0, 0, 1], got {T[3].tolist()}"
    R = T[:3, :3]
    ortho = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if ortho > RIGID_TOLERANCE or abs(det - 1) > RIGID_TOLERANCE:
        return (
            f"rotation part is not a rotation (max |R^T R - I| = {ortho:.2g}, det = {det:.4g}; "
            f"tolerance {RIGID_TOLERANCE:g}): give a rigid transform without scale or shear"
        )
    if float(np.linalg.norm(T[:3, 3])) > MAX_POSE_TRANSLATION_M:
        return f"camera centre is more than {MAX_POSE_TRANSLATION_M:g} m from the origin"
    return None


class ScaleHint(BaseModel):
    """What the user knows about the metric scale: exactly one of baseline_m, known_distance, poses."""

    model_config = ConfigDict(extra="forbid")

    baseline_m: float | list[float] | None = Field(
        None,
        description="metres between the camera centres of views 1 and 2, or a list with one per adjacent "
        f"pair (1-2, 2-3, ...); each in {list(BASELINE_RANGE_M)}",
    )
    known_distance: KnownDistance | None = Field(
        None, description="two pixels of one view and the metric distance between the points seen there"
    )
    poses: list[Matrix4] | None = Field(
        None, description="one 4x4 camera-to-world matrix per view, metres (e.g. ARKit / ARCore poses)"
    )
    convention: PoseConvention = Field(
        "opencv",
        description="camera axes of `poses`: 'opencv' (x right, y down, z forward) or 'arkit' (OpenGL: "
        "x right, y up, z backward)",
    )

    @field_validator("baseline_m")
    @classmethod
    def _baseline(cls, v):
        if isinstance(v, list):
            if not v:
                raise ValueError("give one baseline or a non-empty list with one per adjacent pair")
            return [_finite_in(x, *BASELINE_RANGE_M, f"baseline_m[{i}]") for i, x in enumerate(v)]
        return v if v is None else _finite_in(v, *BASELINE_RANGE_M, "baseline_m")

    @field_validator("poses")
    @classmethod
    def _poses(cls, v):
        if v is None:
            return v
        if len(v) < 2:
            raise ValueError(f"give one 4x4 camera-to-world matrix per view (at least 2), got {len(v)}")
        for i, T in enumerate(v):
            why = rigid_error(np.asarray(T, np.float64))
            if why:
                raise ValueError(f"poses[{i}] {why}")
        return v

    @model_validator(mode="after")
    def _exactly_one(self) -> ScaleHint:
        given = [k for k in ("baseline_m", "known_distance", "poses") if getattr(self, k) is not None]
        if len(given) != 1:
            got = ", ".join(given) if given else "none"
            raise ValueError(f"give exactly one of baseline_m, known_distance, poses (got {got})")
        if self.convention != "opencv" and self.poses is None:
            raise ValueError("convention applies to poses only")
        return self

    @property
    def kind(self) -> str:
        """'baseline', 'known_distance' or 'poses' (result.json's scale_source)."""
        if self.baseline_m is not None:
            return "baseline"
        return "known_distance" if self.known_distance is not None else "poses"

    def check_views(self, sizes: Sequence[tuple[int, int]]) -> None:
        """Raise ScaleHintError when the hint does not fit the uploaded views (sizes: (width, height))."""
        n = len(sizes)
        if isinstance(self.baseline_m, list) and len(self.baseline_m) != max(n - 1, 1):
            raise ScaleHintError(
                "scale.baseline_m",
                f"{len(self.baseline_m)} baselines for {n} views: give one number, or one per adjacent pair "
                f"({n - 1})",
            )
        if self.baseline_m is not None and n < 2:
            raise ScaleHintError("scale.baseline_m", "a baseline needs at least two views")
        if self.poses is not None and len(self.poses) != n:
            raise ScaleHintError("scale.poses", f"{len(self.poses)} poses for {n} views: give one per view")
        kd = self.known_distance
        if kd is not None:
            if kd.view >= n:
                raise ScaleHintError("scale.known_distance.view", f"view {kd.view} of {n} (0-based)")
            w, h = sizes[kd.view]
            for name, (x, y) in (("p", kd.p), ("q", kd.q)):
                if not (-0.5 <= x <= w - 0.5 and -0.5 <= y <= h - 0.5):
                    raise ScaleHintError(
                        f"scale.known_distance.{name}",
                        f"[{x:g}, {y:g}] lies outside view {kd.view} ({w}x{h} pixels)",
                    )


class ReconstructOptions(BaseModel):
    """What to run and what to produce."""

    model_config = ConfigDict(extra="forbid")

    model: str = Field("tiny", description="registered model name")
    g_th: float = Field(0.5, gt=0, le=100, description="HPPA normal-gradient threshold")
    merge: MergeOptions = Field(default_factory=MergeOptions)
    snap: SnapOptions = Field(default_factory=SnapOptions)
    min_mask_px: int = Field(
        2500,
        ge=0,
        description="segments smaller than this (pixels at 512x384, scaled to the view) are unlabeled",
    )
    outputs: list[Output] = Field(default_factory=lambda: ["glb", "ply", "views", "json"])
    pose: PoseMode = Field(
        "auto",
        description="relative poses: 'auto' (image matches + the network's metric scale, with the "
        "documented fall-backs to the network), 'matches' (the matched pose whenever one is found), "
        "'network' (the network alone); see docs/twoview.md",
    )
    refine: bool = Field(
        False,
        description="test-time plane refinement against both photos (docs/twoview.md); off by default since "
        "Run 11: its shape gain does not hold on every real set (docs/api.md gives its gain and cost)",
    )
    bundle: bool = Field(
        True,
        description="N > 2 views: one bundle adjustment (pycolmap) over the pairs' tracks and one metric "
        "scale for the scene, in place of the pair-by-pair chain (docs/twoview.md, 'N views')",
    )
    floor_prior: bool = Field(
        False,
        description="fuse the network's metric scale with the camera's height above the floor found in the "
        "photos (a prior fitted on the real training split); docs/twoview.md, 'The floor'",
    )
    focal_from_matches: bool = Field(
        True,
        description="views whose intrinsics are only the prior (intrinsics_source 'prior') get a shared "
        "focal length estimated from the image matches, when the matches determine it (docs/twoview.md)",
    )
    gravity: bool = Field(
        True,
        description="gravity and the room's horizontal axes from the photos' line segments (result.json "
        "'gravity', docs/api.md); false: no gravity step (gravity null)",
    )
    depth_shape: DepthShapeMode = Field(
        "hint",
        description="correct each view's depth shape (not only its scale) by its pair's triangulated "
        "matches, a log-depth remap and per-primitive factors: 'hint' (default) when a scale hint made the "
        "matches metric, 'always', or 'off' (docs/twoview.md, 'Depth shape from the matches')",
    )
    frame: Frame = Field(
        "camera",
        description="the world frame of every export (GLB, USDZ, PLY, COLMAP, nerfstudio): 'camera' (camera "
        "1's OpenCV frame, default) or 'gravity' (z up, the floor at z = 0 where it is known: the scene's "
        "gravity T_world_from_1 applied); result.json's poses stay camera 1's (docs/api.md, 'The export "
        "frame')",
    )
    scale: ScaleHint | None = Field(
        None,
        description="a metric fact the user knows (baseline, one measured distance, or the device's poses); "
        "it sets the scale of everything (docs/api.md 'Known scale'); null: the network's scale",
    )
