"""The names a reconstruction produces: its pipeline stages and its artifact files (one owner for both).

Torch-free on purpose: the API process (no torch) builds its routes and links from it, the worker reports
progress against it, and `plana3r_core.export` writes exactly these files.
"""

from __future__ import annotations

PIPELINE_STAGES = ("preprocess", "encode", "decode", "primitives", "twoview", "merge", "segment")
"""Progress stages of `pipeline.reconstruct`, in order (a stage a run skips is simply not reported)."""

ARTIFACT_FILES: dict[str, str] = {
    "result.json": "application/json",
    "scene.glb": "model/gltf-binary",
    "scene_textured.glb": "model/gltf-binary",
    "primitives.ply": "application/octet-stream",
    "colmap.zip": "application/zip",
    "nerfstudio.zip": "application/zip",
    "pointcloud.ply": "application/octet-stream",
    "scene.usdz": "model/vnd.usdz+zip",
    "layout.json": "application/json",
    "floorplan.svg": "image/svg+xml",
    "floorplan.dxf": "image/vnd.dxf",
}
"""Whole-job artifacts (file name -> media type)."""

VIEW_NAMES = ("segmentation", "labels", "depth", "normal")
"""Per-view images, written as `views/{k}/{name}.png`."""

VIEW_FILES = tuple(f"{name}.png" for name in VIEW_NAMES)
