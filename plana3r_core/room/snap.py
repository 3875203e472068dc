"""Primitives snapped to the room's axes (pipeline step `_snap`, right after `_gravity`, before `_render`).

A primitive whose normal lies within `angle_deg` of a room axis takes that axis:

* **horizontal** (floors, table tops, ceilings): |n·up| >= cos(angle): the normal becomes ±up (its sign:
  normals face the camera that predicted them);
* **vertical** (walls, cabinet fronts): |n·up| <= sin(angle): the normal is made horizontal (its component
  along up removed), and where the lines gave the room's horizontal axes and the horizontal normal lies
  within `angle_deg` of one of them (±), it takes that axis.

Each snapped primitive turns about its own centre by the minimal rotation n -> axis
(`planes.merge.rotate_onto`), so its centre, and with it the centre's depth along its ray from the camera, is
kept; radii are kept.  Everything else (a slanted roof, a board leaning on a wall, a round table's rim) keeps
its own normal: no forced Manhattan world.  Frame: view 1's camera frame (OpenCV), as `Gravity` and the
pipeline's primitives.  A gravity that the lines did not decide (`source` "none": the camera held
upright) snaps nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from plana3r_core.geometry import rotmat_to_quat
from plana3r_core.planes.merge import as_float64, rotate_onto
from plana3r_core.primitives import Primitives
from plana3r_core.room.frame import Gravity

HORIZONTAL, VERTICAL, AXIS = "horizontal", "vertical", "axis"


@dataclass
class SnapReport:
    """What the step did (result.json-friendly through `summary`)."""

    applied: bool
    reason: str
    angle_deg: float
    primitives: int = 0
    horizontal: int = 0  # normals made ±up
    vertical: int = 0  # normals made horizontal, no room axis near
    axis: int = 0  # normals made a horizontal room axis
    kept: int = 0  # off the axes: own normal kept

    def summary(self) -> dict:
        return {
            "applied": self.applied, "reason": self.reason, "angle_deg": self.angle_deg,
            "primitives": self.primitives, "horizontal": self.horizontal, "vertical": self.vertical,
            "axis": self.axis, "kept": self.kept,
        }  # fmt: skip


def _horizontal_axes(up: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """The room's horizontal axes [k, 3] made exactly orthogonal to up (and unit); degenerate ones dropped."""
    out = []
    for a in np.asarray(axes, np.float64).reshape(-1, 3):
        h = a - (a @ up) * up
        n = float(np.linalg.norm(h))
        if n > 1e-6:
            out.append(h / n)
    return np.asarray(out).reshape(-1, 3)


def snap_targets(normals: np.ndarray, gravity: Gravity, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(targets [P, 3], kind [P] of str: HORIZONTAL | VERTICAL | AXIS | ""): the axis each unit normal
    [P, 3] (camera-1 frame) takes, its own normal where it keeps it (kind "")."""
    N = np.asarray(normals, np.float64)
    up = np.asarray(gravity.up, np.float64)
    up = up / np.linalg.norm(up)
    c = N @ up
    cos_t, sin_t = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    target = N.copy()
    kind = np.full(len(N), "", dtype=object)
    hor = np.abs(c) >= cos_t
    target[hor] = np.sign(c[hor])[:, None] * up
    kind[hor] = HORIZONTAL
    ver = np.abs(c) <= sin_t
    h = N[ver] - c[ver, None] * up
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-12)
    k_ver = np.full(len(h), VERTICAL, dtype=object)
    A = _horizontal_axes(up, gravity.axes)
    if len(A):
        dots = h @ A.T  # [m, k]
        best = np.abs(dots).argmax(1)
        bd = dots[np.arange(len(h)), best]
        near = np.abs(bd) >= cos_t
        h[near] = np.sign(bd[near])[:, None] * A[best[near]]
        k_ver[near] = AXIS
    target[ver] = h
    kind[ver] = k_ver
    return target, kind


def snap_primitives(
    prims: Primitives, gravity: Gravity | None, angle_deg: float
) -> tuple[Primitives, SnapReport]:
    """`prims` (camera-1 frame) with the normals near a room axis turned onto it about their centres."""
    if gravity is None or gravity.source == "none":
        why = "no gravity" if gravity is None else f"gravity not decided ({gravity.reason or 'source none'})"
        return prims, SnapReport(False, why, angle_deg, len(prims), kept=len(prims))
    if prims.frame != 0:
        raise ValueError(f"primitives must be in camera 1's frame (frame 0), not {prims.frame}")
    if len(prims) == 0:
        return prims, SnapReport(True, f"gravity from {gravity.source}", angle_deg)
    R = as_float64(prims.rotations)
    N = R[:, :, 2]
    target, kind = snap_targets(N, gravity, angle_deg)
    sel = kind != ""
    R_new = R.copy()
    if sel.any():
        R_new[sel] = rotate_onto(N[sel], target[sel], R[sel])
    quats = rotmat_to_quat(torch.as_tensor(R_new, dtype=torch.float64)).to(prims.quats)
    out = Primitives(centers=prims.centers.clone(), quats=quats, radii=prims.radii.clone(),
                     view=prims.view.clone(), cell=prims.cell.clone(), level=prims.level.clone(),
                     frame=prims.frame)  # fmt: skip
    counts = {k: int((kind == k).sum()) for k in (HORIZONTAL, VERTICAL, AXIS)}
    report = SnapReport(True, f"gravity from {gravity.source}", angle_deg, len(prims), **counts,
                        kept=int((~sel).sum()))  # fmt: skip
    return out, report
