"""`plana3r_core.inputs.resolution`: large uploads are bounded before anything else, K exactly with them."""

from __future__ import annotations

import numpy as np

from plana3r_core.inputs.resolution import bound_view, bounded_size, scale_intrinsics


def test_bounded_size_keeps_small_images_and_the_aspect_of_large_ones() -> None:
    assert bounded_size(480, 640, 2048) == (480, 640)
    assert bounded_size(3000, 4000, None) == (3000, 4000)
    assert bounded_size(3000, 4000, 2048) == (1536, 2048)
    assert bounded_size(4000, 3000, 2048) == (2048, 1536)
    assert bounded_size(1, 10000, 100) == (1, 100)  # never a zero side


def test_scaled_intrinsics_map_pixel_centres_exactly() -> None:
    K = np.array([[1000.0, 0.0, 1999.5], [0.0, 1000.0, 1499.5], [0.0, 0.0, 1.0]])
    K2 = scale_intrinsics(K, (3000, 4000), (1500, 2000))
    # the same ray through a pixel centre: u' + 0.5 = s (u + 0.5), s = 1/2
    X = np.array([0.3, -0.2, 2.0])
    u = K @ X / X[2]
    u2 = K2 @ X / X[2]
    np.testing.assert_allclose(u2[:2] + 0.5, (u[:2] + 0.5) / 2, atol=1e-12)
    assert K2[0, 0] == 500.0 and K2[1, 1] == 500.0 and K2[0, 2] == 999.5


def test_bound_view_resizes_image_and_k_together() -> None:
    img = np.zeros((300, 400, 3), np.uint8)
    img[:, 200:] = 255  # right half white: BOX resampling keeps the halves
    K = np.array([[400.0, 0.0, 199.5], [0.0, 400.0, 149.5], [0.0, 0.0, 1.0]])
    out, K2 = bound_view(img, K, max_side=200)
    assert out.shape == (150, 200, 3) and out.dtype == np.uint8
    assert out[:, :100].max() == 0 and out[:, 100:].min() == 255
    np.testing.assert_allclose(K2, scale_intrinsics(K, (300, 400), (150, 200)))
    same, K3 = bound_view(img, K, max_side=400)
    assert same is img and K3 is K
    _, none = bound_view(img, None, max_side=200)
    assert none is None
