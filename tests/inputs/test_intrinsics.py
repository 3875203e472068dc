"""`plana3r_core.inputs.intrinsics`: the one Intrinsics type, its two input shapes and its rules."""

from __future__ import annotations

import math

import pytest

from plana3r_core.inputs.intrinsics import FOCAL_RANGE, Intrinsics, IntrinsicsError

K = {"fx": 500.0, "fy": 510.0, "cx": 319.5, "cy": 239.5}


def test_mapping_and_matrix_are_the_same_intrinsics() -> None:
    a = Intrinsics.from_mapping(K).checked(640, 480)
    b = Intrinsics.from_matrix(a.matrix())
    assert a == b and a.as_dict() == K
    assert a.matrix().tolist() == [[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "item, message",
    [
        ([500, 500, 319.5, 239.5], "intrinsics 3 must be an object"),
        ({**K, "skew": 0}, "unknown fields ['skew']"),
        ({**K, "fx": "500"}, "fx must be a number"),
        ({**K, "fy": True}, "fy must be a number"),
        ({**K, "cx": 10**400}, "cx is not finite"),
    ],
)
def test_bad_mappings_name_the_field_and_the_image(item, message) -> None:
    with pytest.raises(IntrinsicsError) as e:
        Intrinsics.from_mapping(item, index=3)
    assert message in str(e.value)


@pytest.mark.parametrize(
    "M, message",
    [
        ([[1, 2], [3, 4]], "expected a 3x3 matrix, got shape [2, 2]"),
        ([[500, 1, 320], [0, 500, 240], [0, 0, 1]], "expected [[fx, 0, cx]"),
        ([[500, 0, 320], [0, 500, 240], [0, 0, 2]], "expected [[fx, 0, cx]"),
        ([[math.nan, 0, 320], [0, 500, 240], [0, 0, 1]], "must be finite"),
        ("not a matrix", "not a numeric 3x3 matrix"),
    ],
)
def test_bad_matrices(M, message) -> None:
    with pytest.raises(IntrinsicsError) as e:
        Intrinsics.from_matrix(M)
    assert message in str(e.value)


def test_focal_range_is_relative_to_the_image_width() -> None:
    lo, hi = FOCAL_RANGE
    for f in (lo * 640, hi * 640):  # the bounds are inclusive
        Intrinsics(f, f, 319.5, 239.5).checked(640, 480)
    for f in (lo * 640 * 0.99, hi * 640 * 1.01):
        with pytest.raises(IntrinsicsError, match="outside 0.05..50 x the image width"):
            Intrinsics(f, 500.0, 319.5, 239.5).checked(640, 480)
    with pytest.raises(IntrinsicsError, match="intrinsics 0: fy is not finite"):
        Intrinsics(500.0, math.inf, 319.5, 239.5).checked(640, 480)


def test_principal_point_inside_the_image() -> None:
    for cx, cy in ((-0.5, -0.5), (639.5, 479.5)):  # the outer pixel edges are inside
        Intrinsics(500.0, 500.0, cx, cy).checked(640, 480)
    for cx, cy in ((-0.51, 240.0), (320.0, 479.51), (640.0, 240.0)):
        with pytest.raises(IntrinsicsError, match=r"principal point .* outside the 640x480 image"):
            Intrinsics(500.0, 500.0, cx, cy).checked(640, 480)
