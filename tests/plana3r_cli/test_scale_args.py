"""--baseline, --known-distance, --poses of `plana3r reconstruct` and `plana3r submit` -> options.scale."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from PIL import Image

from plana3r_cli.main import main
from plana3r_core.commands.scale_args import add_scale_arguments, scale_from_args


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_scale_arguments(p)
    return p.parse_args(list(argv))


def test_each_flag_gives_its_hint(tmp_path) -> None:
    assert scale_from_args(_args()) is None
    assert scale_from_args(_args("--baseline", "0.5")) == {"baseline_m": 0.5}
    kd = scale_from_args(_args("--known-distance", "10,20.5, 300,40,1.2"))
    assert kd == {"known_distance": {"view": 0, "p": [10.0, 20.5], "q": [300.0, 40.0], "distance_m": 1.2}}
    eye = np.eye(4).tolist()
    f = tmp_path / "poses.json"
    f.write_text(json.dumps([eye, eye]))
    assert scale_from_args(_args("--poses", str(f))) == {"poses": [eye, eye]}
    f.write_text(json.dumps({"poses": [eye, eye], "convention": "arkit"}))
    assert scale_from_args(_args("--poses", str(f))) == {"poses": [eye, eye], "convention": "arkit"}


def test_bad_flags_say_what_is_wrong(tmp_path) -> None:
    with pytest.raises(ValueError, match="X1,Y1,X2,Y2,METRES"):
        scale_from_args(_args("--known-distance", "10,20,30"))
    with pytest.raises(ValueError, match="not valid JSON"):
        (tmp_path / "p.json").write_text("{poses")
        scale_from_args(_args("--poses", str(tmp_path / "p.json")))
    with pytest.raises(ValueError, match="cannot read"):
        scale_from_args(_args("--poses", str(tmp_path / "missing.json")))
    with pytest.raises(SystemExit):  # one kind only
        _args("--baseline", "0.5", "--known-distance", "1,2,30,40,1")


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--baseline", "-1"], "scale.baseline_m: baseline_m must be > 0"),
        (["--baseline", "nan"], "scale.baseline_m: baseline_m must be finite"),
        (["--known-distance", "10,10,12,11,1"], "scale.known_distance: p and q are 2.2 px apart"),
        (["--known-distance", "10,10,500,11,1"], "scale.known_distance.q: [500, 11] lies outside view 0"),
    ],
)
def test_reconstruct_refuses_a_bad_hint_naming_the_field(tmp_path, capsys, flags, words) -> None:
    img = tmp_path / "a.png"
    Image.new("RGB", (64, 48), (120, 80, 40)).save(img)
    K = tmp_path / "K.txt"
    K.write_text("60 0 31.5\n0 60 23.5\n0 0 1\n")
    code = main(
        ["reconstruct", str(img), str(img), "--intrinsics", str(K), "--out", str(tmp_path / "o"), *flags]
    )
    assert code == 2
    assert words in capsys.readouterr().err
