"""Pinhole intrinsics of one image: the one type, with the one set of rules every entry point checks.

    K = Intrinsics.from_mapping({"fx": 500, "fy": 500, "cx": 319.5, "cy": 239.5}).checked(640, 480)
    K.matrix()   # [3, 3] float64, pixels of that image; pixel centres at integer coordinates

The rules (checked once, where K enters: the API's upload validation and `pipeline.reconstruct`; the
renderer's own check stays as a backstop):
- fx, fy, cx, cy are finite numbers;
- FOCAL_RANGE: each focal length lies in [0.05, 50] x the image width (a horizontal field of view between
  about 1.1 and 169 degrees: anything outside is a unit or typing error and can overflow the maths);
- the principal point lies inside the image, [-0.5, W - 0.5] x [-0.5, H - 0.5];
- as a matrix: no skew, last row [0, 0, 1].
Messages name the field and the image, never a function.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

FOCAL_RANGE = (0.05, 50.0)
"""Accepted focal lengths (fx and fy), as multiples of the image width."""

FIELDS = ("fx", "fy", "cx", "cy")


class IntrinsicsError(ValueError):
    """Intrinsics that cannot be used; the message is safe to show to a client."""


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_mapping(cls, item: object, index: int = 0) -> Intrinsics:
        """From a JSON object {fx, fy, cx, cy} (numbers; no other keys)."""
        if not isinstance(item, Mapping):
            raise IntrinsicsError(f"intrinsics {index} must be an object {{fx, fy, cx, cy}}")
        extra = set(item) - set(FIELDS)
        if extra:
            raise IntrinsicsError(f"intrinsics {index}: unknown fields {sorted(map(str, extra))}")
        vals = []
        for name in FIELDS:
            v = item.get(name)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise IntrinsicsError(f"intrinsics {index}: {name} must be a number")
            try:
                vals.append(float(v))
            except OverflowError:  # an integer beyond float range
                raise IntrinsicsError(f"intrinsics {index}: {name} is not finite") from None
        return cls(*vals)

    @classmethod
    def from_matrix(cls, K: object, index: int = 0) -> Intrinsics:
        """From a 3x3 pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
        try:
            M = np.asarray(K, dtype=np.float64)
        except (TypeError, ValueError):
            raise IntrinsicsError(f"intrinsics {index}: not a numeric 3x3 matrix") from None
        if M.shape != (3, 3):
            raise IntrinsicsError(f"intrinsics {index}: expected a 3x3 matrix, got shape {list(M.shape)}")
        if not np.isfinite(M).all():
            raise IntrinsicsError(f"intrinsics {index}: must be finite")
        if M[0, 1] != 0 or M[1, 0] != 0 or not np.allclose(M[2], [0.0, 0.0, 1.0]):
            raise IntrinsicsError(
                f"intrinsics {index}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {M.tolist()}"
            )
        return cls(float(M[0, 0]), float(M[1, 1]), float(M[0, 2]), float(M[1, 2]))

    def checked(self, width: int, height: int, index: int = 0) -> Intrinsics:
        """Self, if usable for a `width` x `height` image; else IntrinsicsError saying why."""
        for name in FIELDS:
            if not math.isfinite(getattr(self, name)):
                raise IntrinsicsError(f"intrinsics {index}: {name} is not finite")
        lo, hi = FOCAL_RANGE
        for name in ("fx", "fy"):
            f = getattr(self, name)
            if not lo * width <= f <= hi * width:
                raise IntrinsicsError(
                    f"intrinsics {index}: {name} = {f:g} px is outside {lo:g}..{hi:g} x the image width "
                    f"({lo * width:g}..{hi * width:g} px for a {width} px wide image)"
                )
        if not (-0.5 <= self.cx <= width - 0.5 and -0.5 <= self.cy <= height - 0.5):
            raise IntrinsicsError(
                f"intrinsics {index}: principal point ({self.cx:g}, {self.cy:g}) is outside the "
                f"{width}x{height} image"
            )
        return self

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    def as_dict(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in FIELDS}
