"""Preprocessing: the published resize/crop, and intrinsics that are exact in both directions."""

from __future__ import annotations

import numpy as np
import pytest

from plana3r_core.inputs.preprocess import check_intrinsics, plan_geometry, prepare_image

# (W, H) uploaded -> expected network (W, H) at long side 512, and the crop's (left, top)
CASES = [
    ((640, 480), (512, 384), (0, 0)),  # 4:3 landscape: no crop
    ((480, 640), (384, 512), (0, 0)),  # portrait: kept portrait (no transpose)
    ((500, 500), (512, 384), (0, 64)),  # square: cropped to 4:3
    ((541, 361), (512, 336), (0, 3)),  # odd sizes: 512x342 -> 512x336
    ((1296, 968), (512, 368), (0, 7)),  # ScanNet colour
    ((200, 150), (512, 384), (0, 0)),  # upscaled
    ((777, 333), (512, 208), (0, 5)),  # odd, wide: 512x219 -> 512x208
]


@pytest.mark.parametrize(("size", "net", "offset"), CASES)
def test_published_resize_and_crop(size, net, offset) -> None:
    W, H = size
    g = plan_geometry(H, W, long_side=512)
    assert g.network_size == (net[1], net[0])
    assert g.crop[:2] == offset
    assert g.network_size[0] % 16 == 0 and g.network_size[1] % 16 == 0
    assert max(g.resized_size) == 512


def test_tiny_working_resolution() -> None:
    assert plan_geometry(480, 640, long_side=256).network_size == (192, 256)
    assert plan_geometry(256, 256, long_side=256).network_size == (192, 256)


def _intrinsics(W: int, H: int) -> np.ndarray:
    return np.array([[0.9 * W, 0.0, 0.48 * W + 1.3], [0.0, 0.85 * W, 0.53 * H - 2.1], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(("size", "net", "offset"), CASES)
def test_intrinsics_round_trip(size, net, offset) -> None:
    W, H = size
    g = plan_geometry(H, W)
    K = _intrinsics(W, H)
    K_net = g.intrinsics_to_network(K)
    np.testing.assert_allclose(g.intrinsics_to_uploaded(K_net), K, rtol=1e-12, atol=1e-9)
    # a 3-D point projects to corresponding pixels in both images
    X = np.array([0.3, -0.2, 2.0])
    uv_up = (K @ X)[:2] / X[2]
    uv_net = (K_net @ X)[:2] / X[2]
    np.testing.assert_allclose(g.pixels_to_uploaded(uv_net), uv_up, atol=1e-9)


def _blob_image(W: int, H: int, u: float, v: float, sigma: float) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)  # pixel (u, v) has its centre at integer coordinates
    img = 40 + 200 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma**2))
    return np.repeat(np.round(img).astype(np.uint8)[..., None], 3, axis=2)


@pytest.mark.parametrize(("size", "net", "offset"), CASES)
def test_resampled_pixels_follow_the_intrinsics(size, net, offset) -> None:
    """The network image really is the uploaded image seen through K_net: a blob's centroid lands where K_net
    projects it.  (The published scaling, cx' = s*cx, is off by (s - 1)/2 pixels: 0.3 px for ScanNet.)"""
    W, H = size
    u, v = 0.43 * W + 0.37, 0.56 * H - 0.21
    sigma = max(W, H) / 512 * 4.0  # ~4 network pixels
    tensor, g = prepare_image(_blob_image(W, H, u, v, sigma), long_side=512)
    img = (tensor[0].numpy() + 1) / 2 * 255 - 40
    img = np.clip(img, 0, None)
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    centroid = np.array([(img * xx).sum(), (img * yy).sum()]) / img.sum()
    expected = (g.affine @ np.array([u, v, 1.0]))[:2]
    np.testing.assert_allclose(centroid, expected, atol=0.06)


def test_prepare_image_range_and_shape() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(361, 541, 3), dtype=np.uint8)
    tensor, g = prepare_image(image, long_side=256)
    assert tuple(tensor.shape) == (3, *g.network_size)
    assert tensor.min() >= -1 and tensor.max() <= 1
    black = prepare_image(np.zeros((48, 64, 3), np.uint8), long_side=256)[0]
    assert float(black.max()) == -1.0


def test_bad_images_and_intrinsics() -> None:
    with pytest.raises(ValueError, match="too small or too elongated"):
        plan_geometry(10, 1000)
    with pytest.raises(ValueError, match="uint8"):
        prepare_image(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        prepare_image(np.zeros((48, 64), np.uint8))
    K = _intrinsics(640, 480)
    assert check_intrinsics(K, 480, 640) is not None
    for bad, msg in (
        (np.eye(4), "3x3"),
        (np.full((3, 3), np.nan), "finite"),
        (np.diag([-1.0, 1.0, 1.0]), r"fx = -1 px is outside 0.05..50 x the image width"),
        (np.diag([1e300, 500.0, 1.0]), "outside"),
        (np.array([[500.0, 3.0, 320], [0, 500, 240], [0, 0, 1]]), "expected"),
        (np.array([[500.0, 0, 900], [0, 500, 240], [0, 0, 1]]), "outside"),
        ("abc", "numeric"),
    ):
        with pytest.raises(ValueError, match=msg):
            check_intrinsics(bad, 480, 640)
