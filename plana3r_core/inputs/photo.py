"""Photos as files: the one image loader (CLI, worker, benchmarks) and the one rule for orientation and for
the intrinsics of a photo that came without them.  Torch-free: the API's upload validation uses it too.

Orientation: the EXIF `Orientation` tag is applied (`ImageOps.exif_transpose`), so a photo is used as a
person sees it, and every K (given, from EXIF or the prior) refers to those *upright* pixels.  HEIC/HEIF
files (through pillow-heif) come out of the decoder upright already (libheif applies the container's
rotation and pillow-heif resets the tag to 1), so the same rule holds for them.  `upright_size` gives the
upright size from the header alone (the API checks sizes before decoding).

A view's K when none is given (`photo_intrinsics`), in order:
1. "exif", 35 mm-equivalent: `FocalLengthIn35mmFilm` as camera makers define it, on the diagonal,
   fx = fy = f35 x (image diagonal in pixels) / 43.27 mm (the 36 x 24 mm frame's diagonal); a value outside
   `F35_RANGE_MM` (10-300 mm: 0 means "unknown", and some cameras write absurd values) is skipped;
2. "exif", focal length and focal-plane resolution: fx = FocalLength [mm] x FocalPlaneXResolution
   [pixels per unit] / (mm per FocalPlaneResolutionUnit: 2 inch = 25.4, 3 cm = 10, 4 mm = 1, 5 um = 0.001;
   1 "no unit" is unusable).  The focal-plane resolution refers to the camera's own image size, so for a
   resized photo it is scaled by (its long side) / (the long side of PixelXDimension x PixelYDimension,
   the original size the camera wrote); without those two tags the photo is taken as the original.
   Square pixels (fy = fx).  A result whose 35 mm equivalent falls outside `F35_RANGE_MM` is skipped;
3. "prior": a 26 mm-equivalent phone main camera (`PRIOR_F35_MM`) on the diagonal, fx = fy = 26 x (image
   diagonal in pixels) / 43.27 (about 67 degrees horizontal on 4:3), the principal point at the image centre.
   This service's users upload phone photos; on the real indoor sets it fits better than COLMAP's
   1.2 x the long side (about 45 degrees; docs/runs/2026-12-25-speed.md).
With EXIF, too, the principal point is the centre of the upright image, ((W - 1) / 2, (H - 1) / 2).
A model that predicts its field of view uses its own prediction ("network") where EXIF has no focal length.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np
from PIL import Image, ImageOps

from plana3r_core.inputs.intrinsics import Intrinsics, IntrinsicsError

FULL_FRAME_DIAGONAL_MM = 43.27
"""Diagonal of the 36 x 24 mm frame: what a 35 mm-equivalent focal length is relative to."""
F35_RANGE_MM = (10.0, 300.0)
"""Accepted 35 mm-equivalent focal lengths (EXIF values outside it fall back to the next source)."""
PRIOR_F35_MM = 26.0
"""The prior's 35 mm-equivalent focal length (a typical phone main camera), on the diagonal."""
IntrinsicsSource = Literal["given", "exif", "prior", "matches", "network"]
"""Where a view's K came from (`intrinsics_source` of `pipeline.reconstruct` and result.json): given by the
caller, EXIF, the prior, estimated from the matches (focal from the fundamental matrix), the FoV network."""
SOURCES: tuple[str, ...] = get_args(IntrinsicsSource)

ORIENTATION = 0x0112
EXIF_IFD = 0x8769
FOCAL_LENGTH = 0x920A
FOCAL_35MM = 0xA405
FOCAL_PLANE_X_RES = 0xA20E
FOCAL_PLANE_UNIT = 0xA210
PIXEL_X_DIMENSION = 0xA002
PIXEL_Y_DIMENSION = 0xA003
UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}
"""FocalPlaneResolutionUnit -> millimetres per unit (2, 3: EXIF; 4, 5: the DNG extension)."""
TRANSPOSING = (5, 6, 7, 8)
"""Orientations that swap width and height."""

_heif_registered = False


def register_heif() -> None:
    """Teach Pillow HEIC/HEIF (pillow-heif); idempotent."""
    global _heif_registered
    if not _heif_registered:
        from pillow_heif import register_heif_opener

        register_heif_opener()
        _heif_registered = True


def open_image(source: str | Path | bytes, formats: list[str] | None = None) -> Image.Image:
    """`Image.open` (header only) of a path or bytes, HEIC/HEIF included."""
    register_heif()
    return Image.open(io.BytesIO(source) if isinstance(source, bytes) else source, formats=formats)


def orientation(img: Image.Image) -> int:
    """The EXIF orientation (1-8; 1 when absent or out of range).  A damaged EXIF block raises, as it
    would in `ImageOps.exif_transpose` (the API refuses such a file)."""
    value = img.getexif().get(ORIENTATION, 1)
    return value if isinstance(value, int) and 1 <= value <= 8 else 1


def upright_size(img: Image.Image, size: tuple[int, int] | None = None) -> tuple[int, int]:
    """(width, height) of the image after its EXIF orientation is applied (`size`: the file's stored
    (width, height) when `img.size` no longer is, e.g. after a JPEG draft)."""
    w, h = size or img.size
    return (h, w) if orientation(img) in TRANSPOSING else (w, h)


def _number(value: object) -> float | None:
    try:
        f = float(value)  # IFDRational, int, float
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if math.isfinite(f) and f > 0 else None


def _exif_ifd(img: Image.Image) -> dict:
    try:
        return dict(img.getexif().get_ifd(EXIF_IFD))
    except Exception:
        return {}


def _f35_ok(fx: float, width: int, height: int) -> bool:
    f35 = fx * FULL_FRAME_DIAGONAL_MM / math.hypot(width, height)
    return F35_RANGE_MM[0] <= f35 <= F35_RANGE_MM[1]


def exif_focal_px(img: Image.Image, size: tuple[int, int] | None = None) -> float | None:
    """The focal length in pixels of the upright image (`size`: its (width, height), default
    `upright_size`), from its EXIF (rules 1 and 2 above), or None."""
    width, height = size or upright_size(img)
    tags = _exif_ifd(img)
    diag = math.hypot(width, height)
    f35 = _number(tags.get(FOCAL_35MM))
    if f35 is not None and F35_RANGE_MM[0] <= f35 <= F35_RANGE_MM[1]:
        return f35 * diag / FULL_FRAME_DIAGONAL_MM
    f_mm, res = _number(tags.get(FOCAL_LENGTH)), _number(tags.get(FOCAL_PLANE_X_RES))
    unit = tags.get(FOCAL_PLANE_UNIT, 2)  # EXIF's default unit is the inch
    if f_mm is None or res is None or unit not in UNIT_MM:
        return None
    fx = f_mm * res / UNIT_MM[unit]  # pixels of the camera's original image
    ox, oy = _number(tags.get(PIXEL_X_DIMENSION)), _number(tags.get(PIXEL_Y_DIMENSION))
    if ox is not None and oy is not None:
        fx *= max(width, height) / max(ox, oy)  # a resized photo (same aspect): scale with it
    return fx if _f35_ok(fx, width, height) else None


def centred(focal_px: float, width: int, height: int) -> Intrinsics:
    """Square pixels, the principal point at the image centre (pixel centres at integer coordinates)."""
    return Intrinsics(focal_px, focal_px, (width - 1) / 2, (height - 1) / 2)


def prior_focal_px(width: int, height: int) -> float:
    """The prior's focal length in pixels: PRIOR_F35_MM x the image diagonal / 43.27."""
    return PRIOR_F35_MM * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM


def prior_intrinsics(width: int, height: int) -> Intrinsics:
    """The prior: a 26 mm-equivalent camera (`prior_focal_px`), square pixels, the principal point at the
    centre."""
    return centred(prior_focal_px(width, height), width, height)


def exif_intrinsics(img: Image.Image, size: tuple[int, int] | None = None) -> Intrinsics | None:
    """K of the upright image (`size` as in `exif_focal_px`) from its EXIF focal length, or None."""
    width, height = size or upright_size(img)
    f = exif_focal_px(img, (width, height))
    if f is None:
        return None
    try:
        return centred(f, width, height).checked(width, height)
    except IntrinsicsError:
        return None


@dataclass(frozen=True)
class Photo:
    """A loaded photo: upright RGB pixels and the K its EXIF gives (None: no usable focal length tag)."""

    pixels: np.ndarray  # uint8 [H, W, 3], EXIF orientation applied
    exif_k: Intrinsics | None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the upright pixels."""
        return self.pixels.shape[1], self.pixels.shape[0]


def load_photo(source: str | Path | bytes) -> Photo:
    """Read an image file (a path or its bytes): EXIF orientation applied, RGB uint8, and its EXIF K."""
    with open_image(source) as im:
        pixels = np.asarray(ImageOps.exif_transpose(im).convert("RGB"), dtype=np.uint8).copy()
        exif_k = exif_intrinsics(im, (pixels.shape[1], pixels.shape[0]))
    return Photo(pixels, exif_k)


def load_image(source: str | Path | bytes) -> np.ndarray:
    """Read an image file as a person sees it: EXIF orientation applied, RGB uint8 [H, W, 3]."""
    return load_photo(source).pixels


def photo_intrinsics(
    photo: Photo, given: Intrinsics | None, predicts_fov: bool = False
) -> tuple[np.ndarray | None, str]:
    """(K [3, 3] in upright pixels, its source) of one view: given, else EXIF, else the network's (FoV
    models: K None) or the prior."""
    if given is not None:
        return given.matrix(), "given"
    if photo.exif_k is not None:
        return photo.exif_k.matrix(), "exif"
    if predicts_fov:
        return None, "network"
    return prior_intrinsics(*photo.size).matrix(), "prior"
