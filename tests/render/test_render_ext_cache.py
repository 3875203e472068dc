"""One build of the native extension serves every entry point: a process started like `make serve`'s
worker (no `.venv/bin` on PATH, so a system ninja would come first) and a `plana3r reconstruct` from an
activated venv both load the cached build without compiling (ext/loader.py pins the ninja binary)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SYSTEM_PATH = os.pathsep.join(p for p in ("/usr/local/bin", "/usr/bin", "/bin") if Path(p).is_dir())


def _stamp(directory: Path) -> dict[str, tuple[int, int]]:
    return {
        p.name: (p.stat().st_mtime_ns, p.stat().st_size)
        for p in directory.iterdir()
        if p.suffix in (".so", ".o") or p.name == ".ninja_log"
    }


def _run(argv: list[str], cache: Path, path: str) -> str:
    env = {**os.environ, "PLANA3R_EXT_CACHE": str(cache), "PATH": path}
    out = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout + out.stderr


def test_two_entry_points_share_one_build(tmp_path: Path, real_pair_dir: Path) -> None:
    from plana3r_ext.loader import load

    info = load()  # this session's build (compiled here or by an earlier run)
    cache = tmp_path / "cache"
    shutil.copytree(info.directory, cache / info.directory.name, ignore=shutil.ignore_patterns("lock"))
    before = _stamp(cache / info.directory.name)
    assert f"{info.name}.so" in before

    # 1: like the worker of `make serve`: `python -m plana3r_cli ...`, PATH without the venv
    a = _run([sys.executable, "-m", "plana3r_cli", "build-ext", "--no-check"], cache, SYSTEM_PATH)
    assert "native extension loaded (cached build)" in a, a
    # 2: `plana3r reconstruct` (one photo) in an activated venv: the console script, the venv first on PATH
    image, K = real_pair_dir / "rgb" / "0000.jpg", real_pair_dir / "intrinsics.txt"
    argv = [str(BIN / "plana3r"), "reconstruct", str(image), "--intrinsics", str(K), "--outputs", "json"]
    b = _run([*argv, "--out", str(tmp_path / "out")], cache, os.pathsep.join([str(BIN), SYSTEM_PATH]))
    assert "plana3r native extension loaded (cached build)" in b, b
    for out in (a, b):
        assert str(cache / info.directory.name) in out
    assert _stamp(cache / info.directory.name) == before  # nothing was recompiled or relinked
    assert [p.name for p in cache.iterdir()] == [info.directory.name]  # and no second cache key
