"""The world frame of the exports (`options.frame`): the one place where a scene is moved into it.

    ef = export_frame(recon, "gravity")     # or "camera" (today's frame, the default)
    scene = ef.apply(recon)                 # the reconstruction in ef's world (camera: recon itself)

Two frames (docs/api.md, "The export frame"):

- `camera`: world = camera 1's OpenCV frame (x right, y down, z forward), metres. `world_from_1` = I.
- `gravity`: world = the z-up frame of the scene's gravity, `Gravity.T_world_from_1` (room/frame.py, the one
  owner of that transform): z = up, x = the first room axis (else camera 1's x made horizontal), the origin
  on the floor below camera 1 when the floor height is known (the floor is z = 0), else at camera 1.
  Without a gravity decision (`recon.gravity` None, or source `none`) the camera is taken as held upright
  (`Gravity.upright`): still z up, and every file says so (`gravity_source: none`).

`apply` moves everything an exporter reads into the world: the primitives (raw and snapped), the plane
instances (normal, offset, boundary, centroid), each view's pose (`ViewResult.T_1_from_k` then holds
T_world_from_k). Image-space data (depth maps, camera-k normals, labels, matches' pixels) is unchanged.
The exporters then only label the frame and rotate into their own axis convention with `yup_from_world`
(glTF, USD: +Y up) or `zup_from_world` (nerfstudio: +Z up); both are fixed axis permutations.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from plana3r_core.options import Frame
from plana3r_core.primitives import Primitives
from plana3r_core.reconstruction import Reconstruction
from plana3r_core.room.frame import Gravity

OPENCV_TO_YUP = np.diag([1.0, -1.0, -1.0])
"""camera 1's OpenCV axes -> glTF / USD +Y up (180° about x: x right, y up, z towards camera 1)."""
ZUP_TO_YUP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
"""a z-up world -> glTF / USD +Y up (-90° about x: x -> x, z -> y, y -> -z)."""
OPENCV_TO_ZUP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
"""camera 1's OpenCV axes -> nerfstudio's +Z up for the camera frame (+X right, +Y forward, +Z camera up)."""
NO_GRAVITY = "the room stage did not run: the camera is taken as held upright"


@dataclass(frozen=True)
class ExportFrame:
    """The world frame of one export run (see the module docstring)."""

    name: Frame  # camera | gravity
    world_from_1: np.ndarray  # [4, 4] camera 1 (OpenCV) -> world
    yup_from_world: np.ndarray  # [3, 3] world -> glTF / USD axes (+Y up)
    zup_from_world: np.ndarray  # [3, 3] world -> a +Z-up frame (nerfstudio)
    gravity: Gravity  # the gravity used (or that would be used, for `camera`: the upright toggle's)
    _moved: list = field(default_factory=list, compare=False, repr=False)  # [(recon, moved)]: the last apply
    _lock: threading.Lock = field(default_factory=threading.Lock, compare=False, repr=False)

    @property
    def label(self) -> str:
        """A short machine-readable name written into every file."""
        return "camera1_opencv" if self.name == "camera" else "gravity_z_up"

    @property
    def upright_decided(self) -> bool:
        return self.gravity.source != "none"

    def describe(self) -> str:
        """One sentence for a file's comment / metadata."""
        if self.name == "camera":
            return "world = camera 1's OpenCV frame (x right, y down, z forward), metres"
        floor = "the floor at z = 0" if self.gravity.floor_height_m is not None else "camera 1 at the origin"
        how = (
            f"gravity from {self.gravity.source} (confidence {self.gravity.confidence:.2f})"
            if self.upright_decided
            else f"gravity not decided (source none: {self.gravity.reason or NO_GRAVITY})"
        )
        return (
            f"world = z-up gravity frame (z up, {floor}; X_world = T_world_from_1 X_camera1), {how}, metres"
        )

    def metadata(self) -> dict[str, Any]:
        """What every file records about its frame (GLB extras, USD customLayerData, JSON fields)."""
        g = self.gravity
        return {
            "frame": self.label,  # camera1_opencv | gravity_z_up
            "frame_option": self.name,  # options.frame: camera | gravity
            "frame_note": self.describe(),
            "world_from_camera1": self.world_from_1.tolist(),
            "gravity_source": g.source,
            "gravity_confidence": float(g.confidence),
            "gravity_reason": g.reason,
            "gravity_up_camera1": [float(x) for x in g.up],
            "gravity_T_world_from_1": g.T_world_from_1.tolist(),
            "floor_height_m": None if g.floor_height_m is None else float(g.floor_height_m),
        }

    def matrix_comment(self) -> str:
        """world_from_camera1 as one line (PLY comments, READMEs)."""
        return "world_from_camera1 (row-major 4x4) = " + " ".join(
            f"{x:.9g}" for x in self.world_from_1.ravel()
        )

    def move_primitives(self, prims: Primitives | None) -> Primitives | None:
        """Primitives of camera 1's frame in this world (the same object for `camera`)."""
        if prims is None or self.name == "camera":
            return prims
        return prims.transformed(torch.as_tensor(self.world_from_1), prims.frame)

    def apply(self, recon: Reconstruction) -> Reconstruction:
        """`recon` expressed in this world (camera: `recon` itself, untouched). The exporters of one
        write_artifacts call share one ExportFrame: the moved scene is computed once per reconstruction."""
        if self.name == "camera":
            return recon
        with self._lock:
            if self._moved and self._moved[0][0] is recon:
                return self._moved[0][1]
            moved = self._move(recon)
            self._moved[:] = [(recon, moved)]
            return moved

    def _move(self, recon: Reconstruction) -> Reconstruction:
        T = self.world_from_1
        R, t = T[:3, :3], T[:3, 3]
        move = self.move_primitives
        planes = []
        for p in recon.planes:
            n = R @ np.asarray(p.normal, np.float64)
            planes.append(
                replace(
                    p,
                    normal=n,
                    offset=float(p.offset - n @ t),
                    boundary=np.asarray(p.boundary, np.float64).reshape(-1, 3) @ R.T + t,
                    centroid=R @ np.asarray(p.centroid, np.float64) + t,
                )
            )
        views = [replace(v, T_1_from_k=T @ np.asarray(v.T_1_from_k, np.float64)) for v in recon.views]
        return replace(
            recon,
            views=views,
            primitives=move(recon.primitives),
            plane_primitives=move(recon.plane_primitives),
            planes=planes,
        )


def ascii_line(text: str) -> str:
    """`text` as one ASCII line (a PLY header comment: a reason with a newline or a degree sign would break
    or refuse the header)."""
    return " ".join(text.replace("°", " deg").split()).encode("ascii", "replace").decode("ascii")


def scene_gravity(recon: Reconstruction) -> Gravity:
    """The scene's gravity, or the honest fall-back when the room stage did not run."""
    return recon.gravity if recon.gravity is not None else Gravity.upright(NO_GRAVITY)


def export_frame(recon: Reconstruction, name: Frame = "camera") -> ExportFrame:
    """The world frame `name` of `recon` (options.frame)."""
    g = scene_gravity(recon)
    if name == "camera":
        return ExportFrame("camera", np.eye(4), OPENCV_TO_YUP, OPENCV_TO_ZUP, g)
    if name == "gravity":
        return ExportFrame("gravity", np.asarray(g.T_world_from_1, np.float64), ZUP_TO_YUP, np.eye(3), g)
    raise ValueError(f"frame must be 'camera' or 'gravity', got {name!r}")


def camera_frame(recon: Reconstruction) -> ExportFrame:
    return export_frame(recon, "camera")
