"""--frame camera|gravity of `plana3r reconstruct` and `plana3r submit` -> options.frame."""

from __future__ import annotations

import argparse
import json

import pytest
from PIL import Image

from plana3r_cli.main import main


def _images(tmp_path):
    img = tmp_path / "a.png"
    Image.new("RGB", (64, 48), (120, 80, 40)).save(img)
    return [str(img), str(img)]


@pytest.mark.parametrize("command", ["reconstruct", "submit"])
def test_a_bad_frame_exits_non_zero_naming_the_flag(tmp_path, capsys, command):
    extra = ["--server", "http://127.0.0.1:9"] if command == "submit" else []
    with pytest.raises(SystemExit) as exc:
        main([command, *_images(tmp_path), "--out", str(tmp_path / "o"), *extra, "--frame", "upright"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--frame" in err and "'upright'" in err and "camera" in err and "gravity" in err, err
    assert not (tmp_path / "o").exists()


def test_reconstruct_passes_the_frame_to_the_options(tmp_path, monkeypatch):
    """The flag reaches ReconstructOptions.frame (the run stops at the first model load)."""
    import plana3r_core.model as model_mod

    seen = {}

    def stop(*a, **k):
        raise ValueError("stopped before the model")

    import plana3r_core.options as options_mod

    real = options_mod.ReconstructOptions

    class Spy(real):
        def __init__(self, **kw):
            super().__init__(**kw)
            seen["frame"] = self.frame

    monkeypatch.setattr(options_mod, "ReconstructOptions", Spy)
    monkeypatch.setattr(model_mod, "load_model", stop)
    K = tmp_path / "K.txt"
    K.write_text("60 0 31.5\n0 60 23.5\n0 0 1\n")
    for flags, expected in (([], "camera"), (["--frame", "gravity"], "gravity")):
        code = main(["reconstruct", *_images(tmp_path), "--intrinsics", str(K), "--out", str(tmp_path / "o"),
                     *flags])  # fmt: skip
        assert code == 2 and seen.pop("frame") == expected


def test_submit_sends_the_frame_only_when_given():
    from plana3r_core.commands.frame_args import add_frame_argument
    from service.client import _form

    p = argparse.ArgumentParser()
    add_frame_argument(p, default=None)
    for flags, expected in (
        ([], None),
        (["--frame", "gravity"], "gravity"),
        (["--frame", "camera"], "camera"),
    ):
        args = p.parse_args(flags)
        args.intrinsics = args.options = args.model = None
        args.baseline = args.known_distance = args.poses = None
        form = _form(args)
        assert json.loads(form.get("options", "{}")).get("frame") == expected
