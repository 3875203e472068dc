"""Rectangle primitives as float64 arrays and their corner vertices (shared by the GLB and PLY writers)."""

from __future__ import annotations

import numpy as np

from plana3r_core.planes.merge import as_float64
from plana3r_core.primitives import Primitives


def rectangle_arrays(prims: Primitives) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres [P, 3], rotations [P, 3, 3], radii [P, 2]) as float64 numpy, computed once per export."""
    return as_float64(prims.centers), as_float64(prims.rotations), as_float64(prims.radii)


def rectangle_corners(C: np.ndarray, R: np.ndarray, r: np.ndarray) -> np.ndarray:
    """[P, 4, 3] corners c + (±r_x) R_x + (±r_y) R_y, counter-clockwise seen from the normal side.

    Corner order (-,-), (+,-), (+,+), (-,+).  With a = r_x R_x and b = r_y R_y each corner is c ± (a + b)
    or c ± (a - b): negating an operand is exact in IEEE arithmetic, so this equals the product with the
    signed radii bit for bit, in a third of the array passes.
    """
    a = R[:, :, 0] * r[:, 0:1]
    b = R[:, :, 1] * r[:, 1:2]
    s = a + b
    t = a - b
    V = np.empty((len(C), 4, 3))
    np.subtract(C, s, out=V[:, 0])
    np.add(C, t, out=V[:, 1])
    np.add(C, s, out=V[:, 2])
    np.subtract(C, t, out=V[:, 3])
    return V
