"""Real processes for service tests: a private redis-server on a free port (never 6379) and workers."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import redis
from PIL import Image

from service.processes import api_argv, free_port, redis_server_argv

REPO = Path(__file__).resolve().parents[2]


@dataclass
class RedisServer:
    dir: Path
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen | None = None
    appendfsync: str = "always"  # the tests' choice; `plana3r serve` and compose ship "everysec"

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            redis_server_argv(self.port, self.dir, appendfsync=self.appendfsync),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        conn = redis.Redis(port=self.port)
        deadline = time.time() + 10
        while True:
            try:
                if conn.ping():
                    break
            except redis.ConnectionError:
                if time.time() > deadline:
                    raise
                time.sleep(0.05)
        conn.close()

    def kill(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()


def service_env(redis_url: str, data_dir: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLANA3R_")}
    env.update(
        {
            "PLANA3R_REDIS_URL": redis_url,
            "PLANA3R_DATA_DIR": str(data_dir),
            "PLANA3R_PIPELINE": "worker.backends:SimulatedBackend",
            "PLANA3R_WORKER_HEARTBEAT_S": "0.5",
            "PLANA3R_WORKER_TTL_S": "2",
            "PLANA3R_REAPER_INTERVAL_S": "0.5",
            "PYTHONPATH": str(REPO),
        }
    )
    env.update(extra)
    return env


def start_worker(env: dict[str, str], log: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "plana3r_cli", "worker", *args],
        env=env,
        cwd=REPO,
        stdout=open(log, "ab"),
        stderr=subprocess.STDOUT,
    )


def start_api(env: dict[str, str], log: Path, port: int) -> subprocess.Popen:
    cmd = api_argv("127.0.0.1", port)
    return subprocess.Popen(cmd, env=env, cwd=REPO, stdout=open(log, "ab"), stderr=subprocess.STDOUT)


def wait_http(url: str, timeout: float = 30.0) -> None:
    import httpx

    deadline = time.time() + timeout
    while True:
        try:
            if httpx.get(url, timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.time() > deadline:
            raise TimeoutError(f"{url} not ready after {timeout} s")
        time.sleep(0.2)


def wait_workers(conn: redis.Redis, n: int, timeout: float = 120.0, prefix: str = "plana3r") -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if len(list(conn.scan_iter(match=f"{prefix}:worker:*"))) >= n:
            return
        time.sleep(0.1)
    raise TimeoutError(f"fewer than {n} workers came up in {timeout} s")


def stop_procs(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def png_bytes(w: int = 64, h: int = 48, color=(120, 80, 40)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), color).save(buf, format="PNG")
    return buf.getvalue()


def jpeg_bytes(w: int = 64, h: int = 48) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (10, 200, 30)).save(buf, format="JPEG")
    return buf.getvalue()


def photo_jpeg(w: int = 320, h: int = 240, mode: str = "RGB", seed: int = 0) -> bytes:
    """A photo-like JPEG (gradient + noise: a long entropy-coded stream, unlike a flat test colour)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    base = np.linspace(0, 255, w * h * 3).reshape(h, w, 3)
    px = (base + rng.normal(0, 20, base.shape)).clip(0, 255).astype(np.uint8)
    img = Image.fromarray(px)
    if mode != "RGB":
        img = img.convert(mode)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def jpeg_scan_start(data: bytes) -> int:
    """Offset of the first byte after a JPEG's SOS segment (where the entropy-coded data begins)."""
    sos = data.index(b"\xff\xda")
    return sos + 2 + int.from_bytes(data[sos + 2 : sos + 4], "big")


def intr(w: int = 64, h: int = 48) -> dict[str, float]:
    return {"fx": 0.9 * w, "fy": 0.9 * w, "cx": (w - 1) / 2, "cy": (h - 1) / 2}


def wait_status(client, job_id: str, statuses: tuple[str, ...], headers=None, timeout: float = 60.0) -> dict:
    deadline = time.time() + timeout
    body: dict = {}
    while time.time() < deadline:
        r = client.get(f"/v1/jobs/{job_id}", headers=headers or {})
        assert r.status_code == 200, r.text
        body = r.json()
        if body["status"] in statuses:
            return body
        time.sleep(0.1)
    raise TimeoutError(f"job {job_id} still {body.get('status')} after {timeout} s: {body}")


def exif_photo(
    pixels, fmt: str = "JPEG", orientation: int | None = None, focal_35mm: int | None = None
) -> bytes:
    """A photo file with real EXIF written by Pillow (HEIF through pillow-heif): the orientation tag and
    FocalLengthIn35mmFilm, where given."""
    from plana3r_core.inputs.photo import EXIF_IFD, FOCAL_35MM, ORIENTATION, register_heif

    register_heif()
    exif = Image.Exif()
    if orientation is not None:
        exif[ORIENTATION] = orientation
    if focal_35mm is not None:
        exif.get_ifd(EXIF_IFD)[FOCAL_35MM] = focal_35mm
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format=fmt, exif=exif.tobytes(), quality=90)
    return buf.getvalue()


def real_pair_upload(pair_dir: Path) -> tuple[dict[str, float], list]:
    """A real fixture pair as an upload: its K as the API's intrinsics object, and the `images` form files."""
    K = json.loads((pair_dir / "scene.json").read_text())["K"]
    intr = {"fx": K[0][0], "fy": K[1][1], "cx": K[0][2], "cy": K[1][2]}
    files = [("images", (p.name, p.read_bytes(), "image/jpeg")) for p in sorted((pair_dir / "rgb").iterdir())]
    return intr, files
