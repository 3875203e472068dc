"""Start a real Plana3R stack for browser tests: a private Redis, worker(s) and the API on free ports."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx

from service.processes import free_port

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


@dataclass
class LiveServer:
    url: str
    data_dir: Path
    log_path: Path
    api_key: str | None

    def log_tail(self, n: int = 60) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return "(no log)"


def _wait_ready(url: str, proc: subprocess.Popen, timeout_s: float, log: Path) -> None:
    deadline = time.monotonic() + timeout_s
    last = ""
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(
                f"the server exited with {proc.returncode}:\n{log.read_text(errors='replace')[-4000:]}"
            )
        try:
            r = httpx.get(url + "/readyz", timeout=2)
            if r.status_code == 200 and r.json().get("ready"):
                return
            last = r.text
        except httpx.HTTPError as exc:
            last = str(exc)
        time.sleep(0.5)
    raise RuntimeError(
        f"server not ready after {timeout_s} s: {last}\n{log.read_text(errors='replace')[-4000:]}"
    )


@contextlib.contextmanager
def live_server(
    tmp: Path, *, api_key: str | None = None, env: dict[str, str] | None = None, ready_timeout_s: float = 240
) -> Iterator[LiveServer]:
    """`plana3r serve` on a free port, own data dir; no PLANA3R_REDIS_URL, so it starts a private Redis.

    Stopped with SIGTERM on exit (serve stops the API, the workers and its Redis itself).
    """
    port = free_port()
    data_dir = tmp / "data"
    log = tmp / "serve.log"
    e = {k: v for k, v in os.environ.items() if not k.startswith("PLANA3R_")}
    e.update(
        PLANA3R_DATA_DIR=str(data_dir),
        PLANA3R_DEVICE="cpu",
        PYTHONUNBUFFERED="1",
    )
    if api_key:
        e["PLANA3R_API_KEYS"] = api_key
    e.update(env or {})
    cmd = [str(BIN / "plana3r"), "serve", "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    if shutil.which(cmd[0]) is None:
        cmd = [sys.executable, "-m", "plana3r_cli", *cmd[1:]]
    with log.open("wb") as out:
        proc = subprocess.Popen(
            cmd, cwd=REPO, env=e, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        url = f"http://127.0.0.1:{port}"
        _wait_ready(url, proc, ready_timeout_s, log)
        yield LiveServer(url=url, data_dir=data_dir, log_path=log, api_key=api_key)
    finally:
        _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM `plana3r serve` (it stops its API, workers and private Redis in order); SIGKILL if it hangs."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
