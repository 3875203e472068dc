"""`plana3r submit`'s intrinsics file formats."""

from __future__ import annotations

import json

import pytest

from service.client import load_intrinsics

K = {"fx": 570.0, "fy": 571.0, "cx": 320.0, "cy": 240.0}
M = [[570.0, 0.0, 320.0], [0.0, 571.0, 240.0], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    "text, expected",
    [
        ("570 0 320\n0 571 240\n0 0 1\n", K),
        (json.dumps(K), K),
        (json.dumps(M), K),
        (
            json.dumps([K, {"fx": 1, "fy": 2, "cx": 3, "cy": 4}]),
            [K, {"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0}],
        ),
        (json.dumps([M, M]), [K, K]),
    ],
)
def test_intrinsics_formats(tmp_path, text, expected):
    p = tmp_path / "K"
    p.write_text(text)
    assert load_intrinsics(p) == expected


def test_bad_intrinsics_file(tmp_path):
    p = tmp_path / "K.txt"
    p.write_text("1 2 3\n")
    with pytest.raises(ValueError):
        load_intrinsics(p)
