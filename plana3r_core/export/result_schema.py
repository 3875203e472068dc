"""The schema of `result.json` (shared by the library, the CLI and the service's `GET /v1/jobs/{id}/result`).

Frames and units: everything is in view 1's camera frame (OpenCV axes: x right, y down, z forward),
metres.  `T_1_from_k` maps camera-k coordinates into camera-1 coordinates; `quaternion_wxyz` / `translation_m`
are its rotation (unit, w >= 0) and translation.  A plane is {X : normal·X + offset = 0}; normals face the
cameras, so offset > 0 is camera 1's distance to the plane.  Pixel counts are per view, at the uploaded
resolution, counting the pixels labelled with the plane in that view's segmentation.

Lengths: every field that holds metres carries a mark in its `json_schema_extra`: `METRES` (a length at the
result's final scale), `SQUARE_METRES`, `POSE` (a 4x4 rigid transform whose translation is in metres) or
`NETWORK_METRES` (by design the network's value before any hint, e.g. `scale.network_m`); `PIXELS` marks a
field named like a length that counts pixels.  `length_fields()`
lists them by path.  The marked fields at the final scale follow the one rescale (`scaling.rescale_run`):
tests/twoview/test_scale_lengths.py runs each hint on a synthetic room and checks every marked field, and
fails on a field whose name says metres (`*_m`, `*_m2`, `T_*`, `offset`, `centroid`, `boundary`) without a
mark.  A new metric field: mark it here, and draw it from the run after `_scale` (or scale it in
`rescale_run`).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from plana3r_core.inputs.photo import IntrinsicsSource

SCHEMA_VERSION = 1

METRES = {"unit": "m"}  # a length at the result's final scale
SQUARE_METRES = {"unit": "m2"}
POSE = {"unit": "pose"}  # 4x4 rigid transform, translation in metres
NETWORK_METRES = {"unit": "m", "scale": "network"}  # the network's value, before any hint (never rescaled)
PIXELS = {"unit": "px"}  # a field whose name could be a length (width, height) but counts pixels
LENGTH_UNITS = ("m", "m2", "pose")

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Row3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Row4 = Annotated[list[float], Field(min_length=4, max_length=4)]
RGB = Annotated[list[Annotated[int, Field(ge=0, le=255)]], Field(min_length=3, max_length=3)]


def _finite(values: list) -> None:
    flat = [x for row in values for x in (row if isinstance(row, list) else [row])]
    if not all(math.isfinite(x) for x in flat):
        raise ValueError("values must be finite")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TwoViewSummary(_Model):
    """Where the pose of view k (k > 0) relative to view k-1 came from (docs/twoview.md)."""

    pose_source: Literal["matches", "matches_rotation", "network"] = Field(
        description="matches: rotation and translation direction from image matches, length from the "
        "network's depth (metric scale); matches_rotation: rotation from the matches, translation from the "
        "network (near pure rotation); network: the network's pose (matching failed or was ambiguous, or "
        "pose=network)"
    )
    pose_reason: str = Field(description="why (the rule of docs/twoview.md that decided)")
    keypoints: Annotated[list[int], Field(min_length=2, max_length=2)] = Field(
        description="SIFT keypoints in view k-1 and view k"
    )
    matches: int = Field(ge=0, description="ratio-tested, mutual matches")
    inliers: int = Field(ge=0, description="essential-matrix inliers in front of both cameras")
    parallax_deg: float | None = Field(
        None, description="median rotation-compensated ray angle of the inliers"
    )
    homography_ratio: float | None = Field(None, description="pose inliers within 1 px of the homography")
    scale_m: float | None = Field(
        None, json_schema_extra=NETWORK_METRES,
        description="metric scale from the network's depth (metres per unit baseline; the translation "
        "length when pose_source is matches); null when none was computed"
    )  # fmt: skip
    scale_confidence: float | None = Field(
        None, ge=0, le=1, description="1 = every point agrees on the scale"
    )
    scale_points: int = Field(0, ge=0, description="depth ratios the scale was computed from (both views)")


class BundleSummary(_Model):
    """N > 2 views: the one bundle adjustment over all pairs (docs/twoview.md, "N views")."""

    status: Literal["adjusted", "chained"] = Field(
        description="adjusted: poses from one bundle adjustment over the pairs' tracks, one metric scale for "
        "the scene; chained: the pair poses chained (bundle adjustment off, or not possible: see reason)"
    )
    reason: str = Field(description="why (the track count, or the rule that kept the chain)")
    tracks: int = Field(0, ge=0, description="tracks over two or more views")
    initial_reprojection_error_px: float | None = Field(
        None, ge=0, description="mean reprojection error over all observations with the chained poses"
    )
    reprojection_error_px: float | None = Field(None, ge=0, description="... after the adjustment")
    scale_factor: float | None = Field(
        None, gt=0, description="the one metric scale: factor from the adjusted scene to the network's depth"
    )
    scale_confidence: float | None = Field(None, ge=0, le=1, description="1 = every observation agrees")
    scale_points: int = Field(0, ge=0, description="depth ratios the scale was computed from")

    @field_validator("initial_reprojection_error_px", "reprojection_error_px", "scale_factor")
    @classmethod
    def _check_finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("values must be finite")
        return v


class FocalEstimateSummary(_Model):
    """The focal length from the matches of a view whose K was only the prior (docs/twoview.md, "Focal")."""

    used: bool = Field(description="true: K's fx = fy is the estimate (intrinsics_source 'matches'); false: "
                       "the prior was kept")  # fmt: skip
    reason: str = Field(description="why (the rule of docs/twoview.md that decided)")
    focal_px: float | None = Field(None, description="the refined estimate (pixels of the images as used); "
                                   "null when the search gave none")  # fmt: skip
    prior_focal_px: float = Field(gt=0, description="the prior's focal length")
    inliers: int = Field(
        0, ge=0, description="essential-matrix inliers at the best focal length of the search"
    )
    matches: int = Field(0, ge=0, description="matches of the pairs the estimate used")
    pairs: int = Field(0, ge=0, description="adjacent pairs the estimate used (shared focal length)")


class DepthShapeSummary(_Model):
    """The depth-shape correction of one view from its pair's triangulated matches (docs/twoview.md, "Depth
    shape"; options.depth_shape)."""

    applied: bool = Field(description="true: the view's primitives were moved along their rays")
    reason: str | None = Field(None, description="why not (null when applied)")
    slope: float | None = Field(None, description="log-depth remap slope b (log z = a + b log d): 1 = one "
                                "factor; > 1: the network's depth range was too narrow")  # fmt: skip
    factor_at_points: float | None = Field(None, gt=0, description="the remap's factor at the points' median "
                                           "network depth")  # fmt: skip
    points: int = Field(0, ge=0, description="triangulated points with a network depth that the fit used")
    spread: float | None = Field(None, ge=0, description="robust spread of the fit's log residuals")
    log_span: float | None = Field(None, ge=0, description="std of the points' log network depth")
    primitives_with_points: int = Field(0, ge=0, description="primitives with their own points (own factor)")
    factor_min: float | None = Field(None, gt=0, description="smallest factor applied to a primitive")
    factor_max: float | None = Field(None, gt=0, description="largest factor applied to a primitive")


class PoseCheck(_Model):
    """A device pose (scale.poses) against the pose the photos gave for one adjacent pair."""

    pair: Annotated[list[int], Field(min_length=2, max_length=2)] = Field(description="0-based views (a, b)")
    pose_source: str = Field(description="what the photos gave (views[b].twoview.pose_source)")
    rotation_diff_deg: float | None = Field(
        None,
        description="angle between the device's and the matched relative rotation (null: no matched pose)",
    )
    direction_diff_deg: float | None = Field(
        None,
        description="angle between the device's and the matched translation direction (null: not compared)",
    )
    contradicted: bool = Field(
        description="rotation_diff_deg > 5 or direction_diff_deg > 30 (plana3r_core.scaling): the photos "
        "contradict the device pose; the device pose is used, the pair is not refined"
    )


class FloorFusionSummary(_Model):
    """The metric scale before and after the floor fusion (options.floor_prior; docs/twoview.md)."""

    network_baseline_m: float = Field(
        json_schema_extra=NETWORK_METRES, description="pair (0, 1) baseline from the network's scale"
    )
    fused_baseline_m: float = Field(
        json_schema_extra=NETWORK_METRES,
        description="the same after the floor fusion (= network when not fused)",
    )
    factor: float = Field(gt=0, description="fused / network: the factor applied to every length")
    floor_factor: float | None = Field(None, description="prior camera height / measured height")
    floor_weight: float = Field(ge=0, le=1, description="the floor's share of the weighted geometric mean")
    reason: str = Field(description="network+floor, no floor, or why the floor was refused")


class ScaleSummary(_Model):
    """How the metric scale was set (docs/api.md "Known scale")."""

    factor: float = Field(description="factor applied to the network-scale reconstruction (1: none)")
    quantity: str | None = Field(None, description="what network_m and hint_m measure")
    network_m: float | None = Field(
        None,
        json_schema_extra=NETWORK_METRES,
        description="the network's own value of that quantity (metres)",
    )
    hint_m: float | None = Field(
        None, json_schema_extra=METRES, description="the user's value (metres; null without a hint)"
    )
    ratio: float | None = Field(None, description="hint_m / network_m: how far the network's scale was")
    pair_factors: list[float] | None = Field(
        None, description="one factor per adjacent pair (several baselines, poses)"
    )
    depth_factors: list[float] | None = Field(
        None, description="per pair, the primitives' (depth) factor where it is not the translation's: a "
        "baseline on a pair without a matched metric pose sets its translation, not its depth"
    )  # fmt: skip
    pose_checks: list[PoseCheck] | None = Field(None, description="poses hint: device vs photos, per pair")
    points_m: list[Vec3] | None = Field(
        None,
        json_schema_extra=METRES,
        description="known distance: the two 3D points used (camera of that view, metres, after scaling)",
    )
    floor_fusion: FloorFusionSummary | None = Field(
        None, description="options.floor_prior without a hint: the scale before and after the floor fusion"
    )


class ViewSummary(_Model):
    index: int = Field(ge=0, description="0-based view index (view 1 of the API is index 0)")
    width: int = Field(gt=0, json_schema_extra=PIXELS)
    height: int = Field(gt=0, json_schema_extra=PIXELS)
    K: Annotated[list[Row3], Field(min_length=3, max_length=3)] = Field(
        description="3x3 intrinsics used, in pixels of the upright image (EXIF orientation applied; pixel "
        "centres at integer coordinates)"
    )
    intrinsics_source: IntrinsicsSource = Field(
        "given",
        description="where K came from: given (uploaded), exif (the photo's focal length tags), prior "
        "(a 26 mm-equivalent phone camera: fx = 26 x the diagonal / 43.27), matches "
        "(focal estimated from the matches), network (the predicted FoV)",
    )
    T_1_from_k: Annotated[list[Row4], Field(min_length=4, max_length=4)] = Field(
        json_schema_extra=POSE, description="4x4 rigid transform camera-k -> camera-1, metres"
    )
    quaternion_wxyz: Annotated[list[float], Field(min_length=4, max_length=4)]
    translation_m: Vec3 = Field(json_schema_extra=METRES)
    num_primitives: int = Field(ge=0, description="primitives predicted from this view")
    num_planes: int = Field(0, ge=0, description="plane instances labelled in this view's segmentation")
    twoview: TwoViewSummary | None = Field(
        None, description="views k > 0: how the pose relative to view k-1 was obtained (null for view 0)"
    )
    reprojection_error_px: float | None = Field(
        None, ge=0, description="N-view bundle adjustment: mean reprojection error of this view's track "
        "observations (pixels, uploaded image); null when the poses were chained"
    )  # fmt: skip
    track_count: int | None = Field(
        None, ge=0, description="N-view bundle adjustment: tracks this view sees; null when chained"
    )
    focal_estimate: FocalEstimateSummary | None = Field(
        None,
        description="views whose K was the prior: the focal length from the matches, used or not and why",
    )
    depth_shape: DepthShapeSummary | None = Field(
        None, description="the depth-shape correction from the matches (null when options.depth_shape is off "
        "or for a single view)"
    )  # fmt: skip

    @field_validator("K", "T_1_from_k", "translation_m", "quaternion_wxyz")
    @classmethod
    def _check_finite(cls, v: list) -> list:
        _finite(v)
        return v

    @field_validator("reprojection_error_px")
    @classmethod
    def _check_error(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("reprojection_error_px must be finite")
        return v

    @field_validator("quaternion_wxyz")
    @classmethod
    def _check_quat(cls, q: list[float]) -> list[float]:
        norm = math.sqrt(sum(x * x for x in q))
        if abs(norm - 1) > 1e-5:
            raise ValueError(f"quaternion_wxyz must be unit, |q| = {norm}")
        if q[0] < 0:
            raise ValueError("quaternion_wxyz must have w >= 0")
        return q


class PlaneDimensionsSummary(_Model):
    """A plane's size in the gravity frame (room.layout.plane_dimensions)."""

    width_m: float = Field(
        json_schema_extra=METRES,
        ge=0,
        description="horizontal extent: along a wall; a horizontal plane's long side",
    )
    height_m: float = Field(
        json_schema_extra=METRES, ge=0, description="vertical extent (about 0 for a horizontal plane)"
    )
    depth_m: float | None = Field(
        None, json_schema_extra=METRES, ge=0, description="a horizontal plane's short side (null otherwise)"
    )
    area_m2: float = Field(
        json_schema_extra=SQUARE_METRES, ge=0, description="area of the plane (= planes[i].area_m2)"
    )
    kind: str = Field(description="floor | ceiling | wall | other (the room stage's label)")
    orientation: Literal["horizontal", "vertical", "slanted"]
    frame: Literal["gravity", "camera-upright"] = Field(
        description="gravity: the scene's gravity frame; camera-upright: no gravity, camera 1 held upright"
    )
    confidence: Literal["hint", "network"] = Field(
        description="hint: a user's baseline, distance or poses set the scale; network: the network's own "
        "scale, so every length is only as good as it (tens of percent on real photos)"
    )
    scale_source: str = Field(description="as the top-level scale_source")


class PlaneSummary(_Model):
    id: int = Field(ge=1, description="instance id = the value in labels.png")
    normal: Vec3 = Field(description="unit normal in camera-1 frame, facing the cameras")
    offset: float = Field(json_schema_extra=METRES, description="metres: normal·X + offset = 0")
    area_m2: float = Field(
        ge=0, json_schema_extra=SQUARE_METRES, description="area of the union of the member rectangles"
    )
    colour: RGB = Field(description="palette colour (also used in the overlays and the GLB)")
    centroid: Vec3 = Field(
        json_schema_extra=METRES, description="area-weighted centroid of the member rectangles, on the plane"
    )
    boundary: list[Vec3] = Field(
        default_factory=list,
        json_schema_extra=METRES,
        description="outer boundary polygon of the plane's union (largest part), on the plane",
    )
    num_primitives: int = Field(ge=1)
    pixel_count: dict[str, int] = Field(description="view index (as a string) -> labelled pixels")
    floor: bool = Field(False, description="this instance is the floor found in the photos (top-level floor)")
    dimensions: PlaneDimensionsSummary | None = Field(None, description="width, height, area in metres")
    kind: Literal["floor", "ceiling", "wall", "other"] = Field(
        "other", description="what the plane is in the room (along gravity): floor, ceiling, wall or other"
    )

    @field_validator("normal")
    @classmethod
    def _check_normal(cls, n: list[float]) -> list[float]:
        _finite(n)
        if abs(math.sqrt(sum(x * x for x in n)) - 1) > 1e-5:
            raise ValueError("normal must be unit")
        return n


class Counts(_Model):
    views: int = Field(ge=0)
    primitives: int = Field(ge=0, description="primitives kept after selection (all views)")
    primitives_assigned: int = Field(ge=0, description="primitives belonging to a plane instance")
    planes: int = Field(ge=0)


class Conventions(_Model):
    frame: str = "camera1_opencv"  # x right, y down, z forward
    units: str = "meters"
    pose: str = "T_1_from_k maps camera-k points into camera 1"
    quaternion: str = "wxyz, unit, w >= 0"
    plane: str = "normal . X + offset = 0, normal facing the cameras"
    depth_png: str = "uint16 millimetres, 0 = invalid"
    labels_png: str = "uint16 plane id, 0 = non-planar"
    normal_png: str = "uint8 RGB = (n + 1) / 2 * 255, camera-k frame, 0 = invalid"


class FloorSummary(_Model):
    """The floor found in pair (0, 1)'s triangulated matches (docs/twoview.md, "The floor")."""

    plane: int | None = Field(description="id of the plane instance marked floor (null: no instance kept)")
    camera_height_m: float = Field(
        gt=0, json_schema_extra=METRES, description="camera 1's height above the floor, final scale"
    )
    normal: Vec3 = Field(description="unit floor normal in camera-1 frame, facing up (the camera)")
    confidence: float = Field(ge=0, le=1, description="area and fit-residual confidence of the cue")
    support: int = Field(ge=0, description="triangulated inlier matches on the floor")


class LayoutWallSummary(_Model):
    id: int
    length_m: float = Field(json_schema_extra=METRES, ge=0)
    height_m: float = Field(json_schema_extra=METRES, ge=0)
    closed: bool = Field(description="a corner at both ends: seen end to end, the length is the wall's")
    plane_ids: list[int]


class LayoutSummary(_Model):
    """The floor plan's numbers (the plan itself: layout.json; only with the `floorplan` output)."""

    walls: list[LayoutWallSummary] = Field(default_factory=list)
    floor_area_m2: float = Field(
        json_schema_extra=SQUARE_METRES,
        ge=0,
        description="inside the walls' outline when they close, else floor seen",
    )
    floor_seen_m2: float = Field(
        json_schema_extra=SQUARE_METRES,
        ge=0,
        description="the union of the floor instances on the floor plane",
    )
    enclosed_area_m2: float | None = Field(
        None, json_schema_extra=SQUARE_METRES, description="area of the outline of the closed walls"
    )
    corners: int = Field(ge=0)
    confidence: Literal["hint", "network"]
    scale_source: str
    gravity_source: str


class SkippedOutput(_Model):
    output: str = Field(description="the file that was asked for and not made")
    reason: str


class GravitySummary(_Model):
    """Gravity and the room's horizontal axes (docs/api.md "Gravity"; plana3r_core.room.gravity)."""

    up: Vec3 = Field(description="unit vector against gravity, in view 1's camera frame")
    axes: list[Vec3] = Field(
        default_factory=list,
        description="0-2 unit horizontal room axes in view 1's camera frame (walls along them), the better "
        "supported first",
    )
    source: Literal["lines", "floor", "network", "none"] = Field(
        description="lines: the photos' vertical vanishing point; floor: the floor found in the matches; "
        "network: the network's upward primitives; none: the camera taken as held upright"
    )
    confidence: float = Field(ge=0, le=1, description="0..1 (0 for none)")
    n_segments: int = Field(ge=0, description="line segments supporting the vertical")
    reason: str = Field(description="why this source (and why not the lines, when they did not decide)")
    floor_height_m: float | None = Field(
        None,
        json_schema_extra=METRES,
        description="camera 1's height above the floor along up (null: no floor known)",
    )
    T_world_from_1: Annotated[list[Row4], Field(min_length=4, max_length=4)] = Field(
        json_schema_extra=POSE,
        description="4x4 rigid map camera-1 -> the z-up world: z = up, x = the first axis (else camera 1's x "
        "made horizontal), the floor at z = 0 where its height is known (else camera 1 at the origin)",
    )

    @field_validator("up", "T_world_from_1")
    @classmethod
    def _check_finite(cls, v: list) -> list:
        _finite(v)
        return v

    @field_validator("up")
    @classmethod
    def _check_unit(cls, v: list[float]) -> list[float]:
        if abs(math.sqrt(sum(x * x for x in v)) - 1) > 1e-5:
            raise ValueError("up must be unit")
        return v


class ExportFrameSummary(_Model):
    """The world of the 3D files of this result (options.frame; export/frame.py, docs/api.md)."""

    frame: Literal["camera", "gravity"] = Field(description="options.frame of the job")
    label: str = Field(description="camera1_opencv or gravity_z_up: the `frame` every 3D file records")
    world_from_camera1: list[list[float]] = Field(
        json_schema_extra=POSE,
        description="4x4: the files' world from camera 1's OpenCV frame (identity for camera); a pose of "
        "this result.json in the files' world is world_from_camera1 @ T_1_from_k",
    )
    gravity_source: Literal["lines", "floor", "network", "none"] = Field(
        description="where the upright came from; none: not decided, the camera taken as held upright"
    )
    note: str = Field(description="the frame in words")


class ResultSummary(_Model):
    """result.json."""

    schema_version: int = SCHEMA_VERSION
    model: str
    conventions: Conventions = Field(default_factory=Conventions)
    views: list[ViewSummary]
    planes: list[PlaneSummary]
    counts: Counts
    scale_source: Literal["network", "baseline", "known_distance", "poses", "network+floor"] = Field(
        "network",
        description="where the metric scale came from: the network's depth, the user's hint, or "
        "network+floor when the floor fusion moved it",
    )
    scale: ScaleSummary | None = None
    scale_warning: str | None = Field(
        None, description="why a hint was not (fully) used, e.g. a known distance on no plane, or a device "
        "pose the photos contradict"
    )  # fmt: skip
    timings_ms: dict[str, float] = Field(default_factory=dict)
    bundle: BundleSummary | None = Field(
        None, description="N > 2 views: the N-view bundle adjustment (null for one or two views)"
    )
    floor: FloorSummary | None = Field(None, description="the floor found in the photos, or null")
    layout: LayoutSummary | None = Field(None, description="the floor plan's numbers (`floorplan` output)")
    layout_warning: str | None = Field(None, description="what the floor plan lacks and why, or null")
    skipped_outputs: list[SkippedOutput] = Field(
        default_factory=list, description="outputs asked for that could not be made, each with its reason"
    )
    gravity: GravitySummary | None = Field(
        None, description="gravity and the room's axes in view 1's frame (null: options.gravity false)"
    )
    export_frame: ExportFrameSummary | None = Field(
        None, description="the world of the 3D files (GLB, USDZ, PLY, COLMAP, nerfstudio); this file stays "
        "in camera 1's frame"
    )  # fmt: skip

    @model_validator(mode="after")
    def _check(self) -> ResultSummary:
        if [v.index for v in self.views] != list(range(len(self.views))):
            raise ValueError("views must be indexed 0..N-1 in order")
        ids = [p.id for p in self.planes]
        if len(set(ids)) != len(ids):
            raise ValueError("plane ids must be unique")
        if self.counts.views != len(self.views) or self.counts.planes != len(self.planes):
            raise ValueError("counts disagree with the lists")
        return self


def _models_in(annotation) -> list[type[BaseModel]]:
    """The schema models inside a field's annotation (through Optional, list, dict, Annotated)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for a in getattr(annotation, "__args__", ()) for m in _models_in(a)]


def schema_fields(model: type[BaseModel] | None = None, prefix: str = "") -> dict[str, object]:
    """Every field of result.json by path (`views[].translation_m`, `scale.floor_fusion.factor`; a list or
    dict level is `[]`): path -> its pydantic FieldInfo."""
    out: dict[str, object] = {}
    for name, info in (model or ResultSummary).model_fields.items():
        path = f"{prefix}{name}"
        out[path] = info
        many = "list[" in str(info.annotation) or "dict[" in str(info.annotation)
        for sub in _models_in(info.annotation):
            out.update(schema_fields(sub, f"{path}[]." if many else f"{path}."))
    return out


def length_fields() -> dict[str, dict]:
    """Every marked length field of result.json by path -> its mark (METRES, SQUARE_METRES, POSE,
    NETWORK_METRES)."""
    fields = {p: f.json_schema_extra for p, f in schema_fields().items()}
    return {p: dict(x) for p, x in fields.items() if isinstance(x, dict) and x.get("unit") in LENGTH_UNITS}
