"""What a job goes through and produces, as the API and the worker see it.

The names themselves have one owner each outside this package, and are only read here:
- pipeline stages and artifact files: `plana3r_core.manifest` (the library writes them);
- which models predict their field of view (intrinsics optional): the model registry,
  `plana3r_core.model.configs` (torch-free to import).
A job adds one stage of its own after the pipeline's: `export` (the worker writes the artifacts).
"""

from __future__ import annotations

from plana3r_core.manifest import ARTIFACT_FILES, PIPELINE_STAGES, VIEW_FILES, VIEW_NAMES

JOB_STAGES = (*PIPELINE_STAGES, "export")
"""Progress stages of a job, in order: the pipeline's, then the worker's export."""

ARTIFACT_LINKS: dict[str, tuple[str, str]] = {
    "result.json": ("result", "result"),
    "scene.glb": ("scene_glb", "scene.glb"),
    "scene_textured.glb": ("scene_textured_glb", "scene_textured.glb"),
    "primitives.ply": ("primitives_ply", "primitives.ply"),
    "colmap.zip": ("colmap_zip", "colmap.zip"),
    "nerfstudio.zip": ("nerfstudio_zip", "nerfstudio.zip"),
    "pointcloud.ply": ("pointcloud_ply", "pointcloud.ply"),
    "scene.usdz": ("scene_usdz", "scene.usdz"),
    "layout.json": ("layout_json", "layout.json"),
    "floorplan.svg": ("floorplan_svg", "floorplan.svg"),
    "floorplan.dxf": ("floorplan_dxf", "floorplan.dxf"),
}
"""How the API links each whole-job artifact: file name -> (its field in a job's `links`, its path under
`/v1/jobs/{id}/`).  The result is served as `/result` (the JSON, validated), the others by file name."""

__all__ = ["ARTIFACT_FILES", "ARTIFACT_LINKS", "JOB_STAGES", "VIEW_FILES", "VIEW_NAMES", "predicts_fov"]


def predicts_fov(model: str) -> bool:
    """Whether `model` predicts its field of view, so that intrinsics are optional for it."""
    from plana3r_core.model.configs import get_config

    try:
        return bool(get_config(model).predicts_fov)
    except (KeyError, ValueError):
        return False
