"""`plana3r serve` (private Redis, worker, API) driven by `plana3r submit`, then stopped with SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import redis
from svc_helpers import REPO, free_port


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_serve_submit_and_shutdown(tmp_path, real_pair_dir):
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLANA3R_")}
    env.update(
        PLANA3R_PIPELINE="worker.backends:SimulatedBackend",
        PLANA3R_REDIS_URL="redis://127.0.0.1:1/0",
        PYTHONPATH=str(REPO),
    )
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        serve = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "plana3r_cli",
                "serve",
                "--port",
                str(port),
                "--workers",
                "1",
                "--data-dir",
                str(tmp_path / "data"),
            ],
            env=env,
            cwd=REPO,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.time() + 60
        while "Plana3R is running at" not in log.read_text():
            assert serve.poll() is None, log.read_text()
            assert time.time() < deadline, log.read_text()
            time.sleep(0.2)
        assert f"http://localhost:{port}/" in log.read_text()
        # the private Redis keeps an AOF under the data dir
        assert list((tmp_path / "data" / "redis").rglob("*.aof*"))

        out_dir = tmp_path / "out"
        imgs = sorted((real_pair_dir / "rgb").iterdir())
        sub = subprocess.run(
            [
                sys.executable,
                "-m",
                "plana3r_cli",
                "submit",
                *map(str, imgs),
                "--intrinsics",
                str(real_pair_dir / "intrinsics.txt"),
                "--server",
                f"http://127.0.0.1:{port}",
                "--out",
                str(out_dir),
            ],
            env=env,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert sub.returncode == 0, sub.stderr + log.read_text()[-3000:]
        assert "succeeded" in sub.stderr
        result = json.loads((out_dir / "result.json").read_text())
        assert [v["width"] for v in result["views"]] == [640, 640]
        assert result["views"][0]["K"][0] == [570.0, 0.0, 320.0]
        assert (out_dir / "scene.glb").read_bytes()[:4] == b"glTF"
        assert sorted(p.name for p in (out_dir / "views" / "1").iterdir()) == [
            "depth.png",
            "labels.png",
            "normal.png",
            "segmentation.png",
        ]

        bad = subprocess.run(
            [
                sys.executable,
                "-m",
                "plana3r_cli",
                "submit",
                *[str(imgs[0])] * 17,
                "--server",
                f"http://127.0.0.1:{port}",
                "--out",
                str(tmp_path / "bad"),
            ],
            env=env,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert bad.returncode == 2 and "invalid-image-count" in bad.stderr

        redis_port = int(
            next(
                line.split("port ")[1].split()[0]
                for line in log.read_text().splitlines()
                if "private redis-server on port" in line
            )
        )
        conf = tmp_path / "data" / "redis" / "redis.conf"  # the private Redis has a generated password
        password = conf.read_text().split("requirepass ", 1)[1].strip()
        conn = redis.Redis(port=redis_port, password=password, decode_responses=True)
        worker_pids = [int(conn.hget(k, "pid")) for k in conn.scan_iter(match="plana3r:worker:*")]
        assert len(worker_pids) == 1
    finally:
        serve.send_signal(signal.SIGTERM)
        code = serve.wait(40)
    assert code == 0, log.read_text()[-3000:]
    assert not _port_open(port) and not _port_open(redis_port)
    for pid in worker_pids:
        assert not os.path.exists(f"/proc/{pid}"), "worker still running"


def test_serve_refuses_public_bind_without_keys(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLANA3R_")}
    env["PYTHONPATH"] = str(REPO)
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "plana3r_cli",
            "serve",
            "--host",
            "0.0.0.0",
            "--port",
            str(free_port()),
            "--data-dir",
            str(tmp_path),
        ],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2 and "PLANA3R_API_KEYS" in p.stderr
    assert not (tmp_path / "redis").exists()  # refused before starting anything
