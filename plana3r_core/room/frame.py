"""The scene's gravity and the z-up world frame built from it (the one owner of both).

Frame conventions: `up` and `axes` are unit vectors in view 1's camera frame (OpenCV: x right, y down,
z forward); `up` points against gravity (for a camera held upright it is about (0, -1, 0)).  The world frame
`T_world_from_1` maps camera-1 coordinates to a z-up frame: z = up, x = the first room axis (else camera 1's
x axis made horizontal), y = z × x; its origin lies on the floor straight below camera 1 when the floor's
height is known (so the floor is z = 0), else at camera 1's centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

GravitySource = Literal["lines", "floor", "network", "none"]
PlaneKind = Literal["floor", "ceiling", "wall", "other"]
CAMERA_UP = np.array([0.0, -1.0, 0.0])  # "held upright": the camera's own -y axis


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"not a direction: {v}")
    return v / n


def z_up_frame(
    up: np.ndarray, axes: np.ndarray | None = None, floor_height_m: float | None = None
) -> np.ndarray:
    """T_world_from_1 (4x4 float64) of the z-up frame for `up` (camera-1 frame).

    axes: [k, 3] horizontal room axes (k = 0..2; the first gives world x, made orthogonal to up).
    floor_height_m: camera 1's height above the floor (the floor is z = 0), None: camera 1 at the origin.
    """
    z = _unit(up)
    ref = None
    if axes is not None and len(axes):
        ref = np.asarray(axes, dtype=np.float64)[0]
    if ref is None or np.linalg.norm(ref - (ref @ z) * z) < 1e-6:
        ref = np.array([1.0, 0.0, 0.0])  # camera 1's x axis, made horizontal
        if np.linalg.norm(ref - (ref @ z) * z) < 1e-6:
            ref = np.array([0.0, 0.0, 1.0])
    x = _unit(ref - (ref @ z) * z)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    if floor_height_m is not None:
        T[2, 3] = float(floor_height_m)
    return T


@dataclass
class Gravity:
    """Gravity and the room's horizontal axes of one scene, in view 1's camera frame."""

    up: np.ndarray  # [3] unit, against gravity
    axes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # [k, 3] unit horizontal axes, k <= 2
    source: GravitySource = "none"  # lines | floor | network | none (camera held upright)
    confidence: float = 0.0  # 0..1
    n_segments: int = 0  # line segments supporting the vertical
    reason: str = ""  # why this source (and why the others were not used)
    floor_height_m: float | None = None  # camera 1's height above the floor along `up` (None: no floor)
    extras: dict = field(default_factory=dict)

    @property
    def T_world_from_1(self) -> np.ndarray:  # noqa: N802 (the pose name of docs/api.md)
        return z_up_frame(self.up, self.axes, self.floor_height_m)

    @classmethod
    def upright(cls, reason: str) -> Gravity:
        """The honest fall-back: nothing decided, the camera taken as held upright."""
        return cls(up=CAMERA_UP.copy(), source="none", confidence=0.0, reason=reason)
