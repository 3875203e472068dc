"""`plana3r serve` heals instead of stopping (issue 14.2), with real processes: a killed API is restarted,
workers that crash-loop leave the API up (not ready, submissions 503 + Retry-After), restarts are logged
and counted in /metrics, and the private Redis has a password."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import redis
from svc_helpers import REPO, free_port, intr, png_bytes, stop_procs

pytestmark = pytest.mark.slow


def _children(pid: int) -> list[tuple[int, str]]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append((int(d.name), cmd))
    return out


def _metric(text: str, name: str, **labels: str) -> float:
    sel = ",".join(f'{k}="{v}"' for k, v in labels.items())
    sel = "\\{" + re.escape(sel) + "\\}" if labels else ""
    m = re.search(rf"^{name}{sel} (\S+)$", text, re.M)
    return float(m.group(1)) if m else 0.0


@pytest.fixture()
def serve(tmp_path):
    procs = []

    def start(**env_extra: str):
        port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("PLANA3R_")}
        env.update(
            PLANA3R_PIPELINE="simulated", PLANA3R_REDIS_URL="redis://127.0.0.1:1/0", PYTHONPATH=str(REPO)
        )
        env.update(env_extra)
        log = tmp_path / "serve.log"
        cmd = [sys.executable, "-m", "plana3r_cli", "serve", "--port", str(port), "--workers", "1"]
        cmd += ["--data-dir", str(tmp_path / "data")]
        with open(log, "wb") as out:
            proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
        procs.append(proc)
        deadline = time.time() + 120
        while "Plana3R is running at" not in log.read_text():
            assert proc.poll() is None and time.time() < deadline, log.read_text()[-3000:]
            time.sleep(0.2)
        return proc, f"http://127.0.0.1:{port}", log

    yield start
    stop_procs(procs)


def _wait(pred, timeout: float, what: str):
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            v = pred()
            if v:
                return v
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_killed_api_is_restarted_and_counted(serve, tmp_path):
    proc, url, log = serve()
    api = [p for p, cmd in _children(proc.pid) if "uvicorn" in cmd]
    assert len(api) == 1
    os.kill(api[0], signal.SIGKILL)
    t0 = time.time()
    _wait(
        lambda: httpx.get(url + "/healthz", timeout=1).status_code == 200 and time.time() - t0 > 0.3,
        60,
        "the API back",
    )
    recovered_s = time.time() - t0
    assert proc.poll() is None  # serve did not stop
    metrics = httpx.get(url + "/metrics", timeout=5).text
    assert _metric(metrics, "plana3r_supervisor_restarts_total", process="api") == 1.0
    assert re.search(r"API exited with -9; restarting it in \d", log.read_text())
    # a worker killed too: replaced, job runs
    worker = next(p for p, cmd in _children(proc.pid) if " worker " in cmd)
    conf = tmp_path / "data" / "redis" / "redis.conf"
    rcmd = next(cmd for _, cmd in _children(proc.pid) if "redis-server" in cmd)
    r = redis.Redis(
        port=int(re.search(r"127\.0\.0\.1:(\d+)", rcmd).group(1)),
        password=conf.read_text().split("requirepass ", 1)[1].strip(),
        decode_responses=True,
    )
    os.kill(worker, signal.SIGKILL)
    t1 = time.time()

    def new_worker_ready() -> bool:
        beats = [r.hgetall(k) for k in r.scan_iter(match="plana3r:worker:*")]
        return any(b.get("ready") == "1" and int(b.get("pid", 0)) != worker for b in beats)

    _wait(new_worker_ready, 60, "a new worker's heartbeat")
    worker_s = time.time() - t1
    files = [("images", (f"{k}.png", png_bytes(), "image/png")) for k in range(2)]
    resp = httpx.post(url + "/v1/jobs", files=files, data={"intrinsics": json.dumps(intr())}, timeout=10)
    assert resp.status_code == 202, resp.text
    print(f"\nserve: API back {recovered_s:.1f} s after SIGKILL, worker replaced in {worker_s:.1f} s")


def test_crash_looping_workers_keep_the_api_up(serve):
    proc, url, log = serve(PLANA3R_PIPELINE="worker.backends:NoSuchBackend")  # every worker exits 3
    body = _wait(
        lambda: (
            (r := httpx.get(url + "/readyz", timeout=2)).status_code == 503
            and "no worker is running" in (r.json()["detail"] or "")
            and r.json()
        ),
        60,
        "readyz saying why",
    )
    assert body["ready"] is False and body["workers"] == 0
    files = [("images", (f"{k}.png", png_bytes(), "image/png")) for k in range(2)]
    r = httpx.post(url + "/v1/jobs", files=files, timeout=10)
    assert r.status_code == 503 and int(r.headers["Retry-After"]) > 0, r.text
    assert r.json()["type"].endswith("/service-unavailable") and "no worker is running" in r.json()["detail"]
    _wait(
        lambda: (
            _metric(
                httpx.get(url + "/metrics", timeout=5).text,
                "plana3r_supervisor_restarts_total",
                process="worker",
            )
            >= 2
        ),
        60,
        "two worker restarts counted",
    )
    assert httpx.get(url + "/healthz", timeout=2).status_code == 200 and proc.poll() is None
    metrics = httpx.get(url + "/metrics", timeout=5).text
    assert _metric(metrics, "plana3r_supervisor_degraded") == 1.0
    assert "could not start: model or extension" in log.read_text()


def test_private_redis_needs_its_password(serve, tmp_path):
    proc, url, log = serve()
    conf = tmp_path / "data" / "redis" / "redis.conf"
    assert conf.stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "data" / "redis").stat().st_mode & 0o777 == 0o700
    password = conf.read_text().split("requirepass ", 1)[1].strip()
    rcmd = next(cmd for _, cmd in _children(proc.pid) if "redis-server" in cmd)
    assert password not in rcmd  # not visible in ps
    port = int(re.search(r"127\.0\.0\.1:(\d+)", rcmd).group(1))  # redis-server's process title
    with pytest.raises(redis.AuthenticationError):
        redis.Redis(port=port).ping()
    assert redis.Redis(port=port, password=password).ping()
