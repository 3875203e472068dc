"""The one image loader: EXIF orientation applied, and a view's K from EXIF or the prior (real EXIF tags
written with Pillow; no private photos)."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from plana3r_core.inputs.intrinsics import Intrinsics
from plana3r_core.inputs.photo import (
    EXIF_IFD,
    FOCAL_35MM,
    FOCAL_LENGTH,
    FOCAL_PLANE_UNIT,
    FOCAL_PLANE_X_RES,
    ORIENTATION,
    PIXEL_X_DIMENSION,
    PIXEL_Y_DIMENSION,
    load_photo,
    open_image,
    photo_intrinsics,
    upright_size,
)


def photo_bytes(
    pixels: np.ndarray, orientation: int | None = None, fmt: str = "JPEG", tags: dict | None = None
) -> bytes:
    """An image file with real EXIF: `orientation` in IFD0, `tags` ({tag id: value}) in the Exif IFD."""
    exif = Image.Exif()
    if orientation is not None:
        exif[ORIENTATION] = orientation
    if tags:
        ifd = exif.get_ifd(EXIF_IFD)
        for k, v in tags.items():
            ifd[int(k)] = v
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, fmt, exif=exif, **({"quality": 95} if fmt == "JPEG" else {}))
    return buf.getvalue()


def blocks(width: int = 64, height: int = 48, cell: int = 16) -> np.ndarray:
    """An upright test picture of flat 16 x 16 cells, each its own colour (survives JPEG)."""
    ys, xs = np.mgrid[0:height, 0:width] // cell
    n = ys * (width // cell) + xs
    return np.stack([(n * 40) % 256, (n * 90 + 60) % 256, 255 - (n * 20) % 256], -1).astype(np.uint8)


def test_35mm_equivalent_on_the_diagonal():
    """fx = f35 x diagonal / 43.27 (a 4:3 phone photo at 26 mm: a 65 degree horizontal field of view)."""
    data = photo_bytes(np.zeros((300, 400, 3), np.uint8), tags={FOCAL_35MM: 26, FOCAL_LENGTH: 4.25})
    K, source = photo_intrinsics(load_photo(data), None)
    expected = 26 * 500 / 43.27  # diagonal of 400 x 300: 500 px
    assert source == "exif"
    assert K[0, 0] == pytest.approx(expected, rel=0.01) and K[1, 1] == pytest.approx(expected, rel=0.01)
    np.testing.assert_allclose(K[:2, 2], [199.5, 149.5])


@pytest.mark.parametrize(("unit", "per_mm"), [(2, 25.4), (3, 10.0), (4, 1.0)])
def test_focal_length_and_focal_plane_resolution(unit, per_mm):
    """A 4032 x 3024 camera with a 5.6 mm wide sensor at 4.25 mm, stored resized to 403 x 302 (the
    focal-plane resolution refers to the camera's 4032 px: scaled by 403 / 4032)."""
    res = 4032 / 5.6 * per_mm  # pixels per unit
    tags = {FOCAL_LENGTH: 4.25, FOCAL_PLANE_X_RES: res, FOCAL_PLANE_UNIT: unit,
            PIXEL_X_DIMENSION: 4032, PIXEL_Y_DIMENSION: 3024}  # fmt: skip
    data = photo_bytes(np.zeros((302, 403, 3), np.uint8), tags=tags)
    K, source = photo_intrinsics(load_photo(data), None)
    expected = 4.25 / 5.6 * 4032 * 403 / 4032
    assert source == "exif" and K[0, 0] == pytest.approx(expected, rel=0.01) and K[1, 1] == K[0, 0]


def test_focal_plane_resolution_of_an_original_size_photo():
    """Without PixelX/YDimension the photo is taken as the camera's original."""
    data = photo_bytes(np.zeros((300, 400, 3), np.uint8), tags={FOCAL_LENGTH: 4.0, FOCAL_PLANE_X_RES: 800.0,
                                                            FOCAL_PLANE_UNIT: 3})  # fmt: skip
    K, source = photo_intrinsics(load_photo(data), None)
    assert source == "exif" and K[0, 0] == pytest.approx(4.0 * 80.0, rel=0.01)


def test_no_exif_gives_the_prior():
    data = photo_bytes(np.zeros((300, 400, 3), np.uint8))
    K, source = photo_intrinsics(load_photo(data), None)
    assert source == "prior"
    f = 26.0 * 500.0 / 43.27  # a 26 mm-equivalent camera on the 500 px diagonal (300.5 px, 67 deg wide)
    np.testing.assert_allclose(K, [[f, 0, 199.5], [0, f, 149.5], [0, 0, 1]])
    assert photo_intrinsics(load_photo(data), None, predicts_fov=True) == (None, "network")


def test_given_intrinsics_win():
    data = photo_bytes(np.zeros((300, 400, 3), np.uint8), tags={FOCAL_35MM: 26})
    K, source = photo_intrinsics(load_photo(data), Intrinsics(350.0, 351.0, 200.0, 150.0))
    assert source == "given" and K[1, 1] == 351.0


@pytest.mark.parametrize(
    "tags",
    [
        {FOCAL_35MM: 0},  # "unknown"
        {FOCAL_35MM: 2000},  # absurd
        {FOCAL_35MM: 5},
        {FOCAL_LENGTH: 4.25, FOCAL_PLANE_X_RES: 720.0, FOCAL_PLANE_UNIT: 1},  # "no unit"
        {FOCAL_LENGTH: 400.0, FOCAL_PLANE_X_RES: 7200.0, FOCAL_PLANE_UNIT: 3},  # a 35 mm equivalent of km
        {FOCAL_LENGTH: 4.25},  # no focal-plane resolution
    ],
)
def test_unusable_exif_falls_back_to_the_prior(tags):
    K, source = photo_intrinsics(load_photo(photo_bytes(np.zeros((300, 400, 3), np.uint8), tags=tags)), None)
    assert source == "prior" and K[0, 0] == pytest.approx(26.0 * 500.0 / 43.27)


def test_absurd_35mm_value_falls_back_to_the_focal_plane_resolution():
    tags = {FOCAL_35MM: 2000, FOCAL_LENGTH: 4.0, FOCAL_PLANE_X_RES: 800.0, FOCAL_PLANE_UNIT: 3}
    K, source = photo_intrinsics(load_photo(photo_bytes(np.zeros((300, 400, 3), np.uint8), tags=tags)), None)
    assert source == "exif" and K[0, 0] == pytest.approx(320.0, rel=0.01)


def _stored(upright: np.ndarray, orientation: int) -> np.ndarray:
    """The pixels a camera stores for a picture seen as `upright` with this EXIF orientation (EXIF 2.3:
    where the stored 0th row and 0th column lie in the visual picture)."""
    u = upright
    return {
        1: u,
        2: u[:, ::-1],  # 0th row top, 0th column right
        3: u[::-1, ::-1],  # bottom, right
        4: u[::-1, :],  # bottom, left
        5: u.transpose(1, 0, 2),  # 0th row left, 0th column top
        6: u.transpose(1, 0, 2)[::-1, :],  # 0th row right, 0th column top (a phone held upright)
        7: u.transpose(1, 0, 2)[::-1, ::-1],  # right, bottom
        8: u.transpose(1, 0, 2)[:, ::-1],  # left, bottom
    }[orientation]


@pytest.mark.parametrize("orientation", range(1, 9))
def test_orientations_give_upright_pixels_and_their_k(orientation):
    upright = blocks()  # 64 x 48, landscape as seen
    stored = np.ascontiguousarray(_stored(upright, orientation))
    data = photo_bytes(stored, orientation, tags={FOCAL_35MM: 28})
    with open_image(data) as im:
        assert upright_size(im) == (64, 48)  # from the header, before decoding
    photo = load_photo(data)
    assert photo.pixels.shape == (48, 64, 3)
    centres = photo.pixels[8::16, 8::16].astype(int)
    assert np.abs(centres - upright[8::16, 8::16].astype(int)).max() <= 12  # JPEG noise, not another cell
    K, source = photo_intrinsics(photo, None)
    assert source == "exif"
    np.testing.assert_allclose(K, [[28 * 80 / 43.27, 0, 31.5], [0, 28 * 80 / 43.27, 23.5], [0, 0, 1]])


def test_fov_of_a_typical_phone_photo():
    """A sanity check of the 35 mm rule: 26 mm on a 4:3 photo is about 65 degrees across."""
    data = photo_bytes(np.zeros((300, 400, 3), np.uint8), tags={FOCAL_35MM: 26})
    K, _ = photo_intrinsics(load_photo(data), None)
    assert 2 * math.degrees(math.atan(200 / K[0, 0])) == pytest.approx(67.3, abs=1.0)
