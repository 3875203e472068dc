"""Deliverables of a reconstruction: result.json, scene.glb, primitives.ply and per-view PNGs.

    paths = write_artifacts(recon, out_dir, options)   # {relative name: path}

Files (k = 0-based view index), each written atomically (temporary name, then rename):

    result.json                 always (schema: plana3r_core.export.result_schema)
    scene.glb                   "glb" in options.outputs
    scene_textured.glb          "glb_textured"
    primitives.ply              "ply"
    colmap.zip                  "colmap": COLMAP sparse model + images (export/colmap.py)
    nerfstudio.zip              "nerfstudio": transforms.json + images + point cloud (export/nerfstudio.py)
    pointcloud.ply              "pointcloud": every valid depth pixel, coloured (export/pointcloud.py)
    scene.usdz                  "usdz": planes for AR Quick Look (export/usdz.py), textured if "glb_textured"
    layout.json                 "floorplan": the floor plan (room/layout.py, export/floorplan.py)
    floorplan.svg, .dxf         "floorplan": the plan drawn (export/floorplan.py, floorplan_dxf.py); left out
                                with a reason in result.json `skipped_outputs` when the layout is empty
    views/{k}/segmentation.png  "views": colour overlay, 0.7·colour + 0.3·image on planar pixels
    views/{k}/labels.png        uint16 plane ids (0 = non-planar)
    views/{k}/depth.png         uint16 millimetres from the refitted planes (0 = invalid)
    views/{k}/normal.png        RGB (n + 1)/2·255 of camera-k normals (0 = invalid)

`recon` must have gone through `plana3r_core.planes.stage.build_planes`.  The 3D files are written in
the world of `options.frame` (export/frame.py: camera 1's frame, or the z-up gravity frame), each saying
which; result.json keeps camera 1's frame and records the export frame in `export_frame`.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from plana3r_core.manifest import VIEW_FILES  # noqa: F401  (re-exported: the one owner is the manifest)
from plana3r_core.options import ReconstructOptions
from plana3r_core.reconstruction import Reconstruction

log = logging.getLogger(__name__)


def _umask() -> int:
    """The process umask, read without changing it where /proc allows (os.umask is process-global)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def _write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, _FILE_MODE)  # mkstemp makes 0600; artifacts are read by the API process too
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _floorplan_tasks(recon: Reconstruction) -> list[tuple[str, Callable[[], bytes]]]:
    """layout.json always; floorplan.svg and floorplan.dxf when the layout has a floor or a wall (else they
    are listed in `recon.skipped_outputs` with the reason)."""
    from plana3r_core.export import floorplan, floorplan_dxf
    from plana3r_core.room.layout import room_layout

    plan = recon.layout = room_layout(recon)
    tasks: list[tuple[str, Callable[[], bytes]]] = [("layout.json", lambda: floorplan.layout_json(plan))]
    reason = floorplan.skip_reason(plan)
    if reason is not None:
        recon.skipped_outputs += [
            {"output": name, "reason": reason} for name in ("floorplan.svg", "floorplan.dxf")
        ]
        return tasks
    tasks.append(("floorplan.svg", lambda: floorplan.floorplan_svg(plan)))
    tasks.append(("floorplan.dxf", lambda: floorplan_dxf.floorplan_dxf(plan)))
    return tasks


def write_artifacts(recon: Reconstruction, out_dir: Path, options: ReconstructOptions) -> dict[str, Path]:
    """Write the deliverables selected by `options.outputs` (result.json always) into out_dir."""
    from plana3r_core.export import colmap, glb, images, nerfstudio, ply, pointcloud, summary, usdz
    from plana3r_core.export.frame import export_frame

    out_dir = Path(out_dir)
    missing = [v.index for v in recon.views if v.labels is None or v.plane_depth is None]
    if missing:
        raise ValueError(
            f"views {missing} have no segmentation: run plana3r_core.planes.stage.build_planes first"
        )
    t0 = time.perf_counter()
    written: dict[str, Path] = {}

    def put(name: str, data: bytes) -> None:
        path = out_dir / name
        _write(path, data)
        written[name] = path

    outputs = set(options.outputs)
    ef = export_frame(recon, options.frame)  # the world of every 3D export (options.frame)
    tasks: list[tuple[str, Callable[[], bytes]]] = []
    if "glb" in outputs:
        tasks.append(("scene.glb", lambda: glb.export_glb(recon, frame=ef)))
    if "glb_textured" in outputs:
        tasks.append(("scene_textured.glb", lambda: glb.export_glb(recon, textured=True, frame=ef)))
    if "ply" in outputs:
        tasks.append(("primitives.ply", lambda: ply.ply_bytes(recon.primitives, recon.primitive_plane, ef)))
    # the exports for other tools (docs/api.md, "Exports")
    if "colmap" in outputs:
        tasks.append(("colmap.zip", lambda: colmap.colmap_zip(recon, ef)))
    if "nerfstudio" in outputs:
        tasks.append(("nerfstudio.zip", lambda: nerfstudio.nerfstudio_zip(recon, ef)))
    if "pointcloud" in outputs:
        tasks.append(("pointcloud.ply", lambda: pointcloud.pointcloud_ply(recon, ef)))
    if "usdz" in outputs:
        usdz_textured = "glb_textured" in outputs
        tasks.append(("scene.usdz", lambda: usdz.export_usdz(recon, textured=usdz_textured, frame=ef)))
    if "floorplan" in outputs:
        tasks += _floorplan_tasks(recon)
    if "views" in outputs:
        for v in recon.views:
            base = f"views/{v.index}/"
            tasks += [
                (base + "segmentation.png", lambda v=v: images.overlay_png(v.image[..., :3], v.labels)),
                (base + "labels.png", lambda v=v: images.labels_png(v.labels)),
                (base + "depth.png", lambda v=v: images.depth_png(v.plane_depth)),
                (base + "normal.png", lambda v=v: images.normal_png(v.plane_normal)),
            ]
    # PNG encoding and file writes release the GIL: run the artifacts concurrently
    workers = max(1, min(len(tasks), os.cpu_count() or 1, 4))
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="export") as pool:
        futures = [(name, pool.submit(lambda n=name, f=fn: put(n, f()))) for name, fn in tasks]
        for _, fut in futures:
            fut.result()
    written = {name: written[name] for name, _ in tasks}  # stable order
    recon.timings_ms["export"] = (time.perf_counter() - t0) * 1e3
    put("result.json", summary.summary_json(recon, ef))
    log.info("wrote %d artifacts to %s in %.0f ms", len(written), out_dir, recon.timings_ms["export"])
    return written
