"""Typed options of one reconstruction job (shared by the pipeline, the CLI and the service's `options`)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Output = Literal["glb", "glb_textured", "ply", "views", "json", "colmap", "nerfstudio", "pointcloud", "usdz"]
PoseMode = Literal["auto", "network", "matches"]


class MergeOptions(BaseModel):
    """Thresholds of the two-pass plane merge (published defaults)."""

    model_config = ConfigDict(extra="forbid")

    normal_angle_deg: float = Field(25.0, gt=0, le=90, description="coarse pass: max normal angle")
    distance_m: float = Field(0.1, gt=0, le=2.0, description="coarse pass: max point-to-plane distance")
    fine_normal_angle_deg: float = Field(15.0, gt=0, le=90, description="fine pass: max normal angle")
    fine_distance_m: float = Field(0.05, gt=0, le=2.0, description="fine pass: max point-to-plane distance")
    min_area_m2: float = Field(0.01, ge=0, description="instances smaller than this are dropped")
    floor: bool = Field(
        True,
        description="the primitives on the floor found in the photos merge into one instance "
        "(docs/planes.md)",
    )


class ReconstructOptions(BaseModel):
    """What to run and what to produce."""

    model_config = ConfigDict(extra="forbid")

    model: str = Field("tiny", description="registered model name")
    g_th: float = Field(0.5, gt=0, le=100, description="HPPA normal-gradient threshold")
    merge: MergeOptions = Field(default_factory=MergeOptions)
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
    refine: bool = Field(True, description="test-time plane refinement against both photos (docs/twoview.md)")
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
