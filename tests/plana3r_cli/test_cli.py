"""The `plana3r` command line: version, command groups, help texts, and `make serve ARGS=...`."""

from __future__ import annotations

import subprocess
from importlib.metadata import version
from pathlib import Path

import pytest

from plana3r_cli.main import COMMANDS, main

REPO = Path(__file__).resolve().parents[2]


def test_version(capsys) -> None:
    for flag in ("--version", "-V"):
        assert main([flag]) == 0
        assert capsys.readouterr().out.strip() == f"plana3r {version('plana3r')}"


def test_a_group_lists_its_commands(capsys) -> None:
    for argv in (["bench"], ["bench", "--help"], ["bench", "-h"]):
        assert main(argv) == 0
        out = capsys.readouterr().out
        assert all(" ".join(k) in out for k in COMMANDS if k[0] == "bench")
        assert "reconstruct" not in out
    assert main(["bench", "no-such"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'bench no-such'" in err and "bench render" in err
    assert main(["no-such"]) == 2


def test_every_option_of_reconstruct_has_help(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["reconstruct", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--render-backend {compiled,reference}\n" in out and "pure-PyTorch twin" in out
    assert "1-16 images" in out


def test_make_serve_passes_args() -> None:
    out = subprocess.run(
        ["make", "-n", "serve", 'ARGS=--port 8080 --host 0.0.0.0'],
        cwd=REPO, capture_output=True, text=True, check=True, timeout=60,
    ).stdout  # fmt: skip
    assert any(line.endswith("plana3r serve --port 8080 --host 0.0.0.0") for line in out.splitlines()), out
