"""Helpers of the reliability suite, built on the service tests' own fixtures and process helpers.

`tests/service/svc_helpers.py` (private redis-server, workers, images) is imported as is; the fixtures in
`tests/service/conftest.py` are loaded under another module name (two folders cannot both import a module
called `conftest`) and re-exported by this folder's conftest.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from service.processes import api_argv

HERE = Path(__file__).resolve().parent
SERVICE_TESTS = HERE.parent / "service"
for _p in (str(SERVICE_TESTS), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import svc_helpers  # noqa: E402  (needs the path above)

_spec = importlib.util.spec_from_file_location("service_tests_conftest", SERVICE_TESTS / "conftest.py")
assert _spec and _spec.loader
svc_conftest = importlib.util.module_from_spec(_spec)
sys.modules["service_tests_conftest"] = svc_conftest
_spec.loader.exec_module(svc_conftest)

KEY_A: str = svc_conftest.KEY_A
KEY_B: str = svc_conftest.KEY_B
AUTH_A: dict[str, str] = svc_conftest.AUTH_A
AUTH_B: dict[str, str] = svc_conftest.AUTH_B
make_settings = svc_conftest.make_settings
RedisServer = svc_helpers.RedisServer
png_bytes = svc_helpers.png_bytes
jpeg_bytes = svc_helpers.jpeg_bytes
intr = svc_helpers.intr
free_port = svc_helpers.free_port
REPO = svc_helpers.REPO

PROBLEM = "application/problem+json"
PROBLEM_FIELDS = ("type", "title", "status", "detail")
# strings that must never reach a client: tracebacks, source locations, server paths
LEAK_MARKERS = ("Traceback", 'File "', '.py"', "site-packages", "/work/", "/tmp/", "/root/", str(REPO))


def header(r: Any, name: str) -> str:
    """A response header from httpx (str values) or schemathesis (list values) responses."""
    headers = r.headers
    v = headers.get(name) or headers.get(name.title()) or headers.get(name.lower())
    if v is None:
        v = next((val for k, val in headers.items() if k.lower() == name.lower()), "")
    return v[0] if isinstance(v, list) else (v or "")


def assert_problem(r: Any, status: int | None = None) -> dict[str, Any]:
    """A valid RFC 9457 body with our media type, a stable type URI and the HTTP status repeated."""
    if status is not None:
        assert r.status_code == status, (r.status_code, r.text[:500])
    assert header(r, "content-type").startswith(PROBLEM), (r.status_code, r.headers, r.text[:300])
    body = r.json()
    assert isinstance(body, dict), body
    for f in PROBLEM_FIELDS:
        assert f in body, (f, body)
    assert isinstance(body["type"], str) and body["type"], body
    assert isinstance(body["title"], str) and isinstance(body["detail"], str), body
    assert body["status"] == r.status_code, body
    return body


def assert_no_leak(text: str, *extra: str) -> None:
    for marker in (*LEAK_MARKERS, *extra):
        assert marker not in text, f"response leaks {marker!r}: {text[:400]}"


def files_of(*blobs: bytes, ctype: str = "image/png") -> list[tuple[str, tuple[str, bytes, str]]]:
    return [("images", (f"{k}.png", b, ctype)) for k, b in enumerate(blobs)]


def good_form(n: int = 2, w: int = 64, h: int = 48) -> tuple[list, dict[str, str]]:
    return files_of(*[png_bytes(w, h) for _ in range(n)]), {"intrinsics": json.dumps(intr(w, h))}


def submit(client: Any, headers: dict[str, str] = AUTH_A, n: int = 2, **kw: Any) -> httpx.Response:
    files, data = good_form(n)
    return client.post("/v1/jobs", files=files, data=data, headers=headers, **kw)


# ---------------------------------------------------------------- a worker's job function, in-process


def run_inline(settings: Any, job_id: str, backend: Any = None, attempt: int = 1) -> dict[str, Any]:
    """Run the real worker job function (`worker.tasks.run_job`) in this process with the simulated
    backend (or `backend`): produces real artifacts in the result store without a worker process."""
    from jobs import lifecycle
    from jobs.metrics import JobMetricsWriter
    from jobs.results import ResultStore
    from jobs.store import JobStore
    from worker import runtime, tasks
    from worker.backends import SimulatedBackend

    if backend is None:
        backend = SimulatedBackend()
        backend.start("tiny", None, "cpu")
    text, raw = lifecycle.connect(settings.redis_url)
    rt = runtime.Runtime(
        settings=settings,
        backend=backend,
        text=text,
        raw=raw,
        store=JobStore(text, settings.queue_prefix),
        results=ResultStore(settings.data_dir),
        metrics=JobMetricsWriter(text, settings.queue_prefix),
        name="inline-worker",
    )
    runtime.install(rt)
    try:
        return tasks.run_job(job_id, attempt)
    finally:
        text.close()
        raw.close()


# ---------------------------------------------------------------- real API and worker processes


def stack_env(redis_url: str, data_dir: Path, **extra: str) -> dict[str, str]:
    """Environment of API and worker processes: the service tests' one, plus keys and this folder on
    PYTHONPATH (for the fault-injection backend)."""
    env = svc_helpers.service_env(redis_url, data_dir)
    env["PLANA3R_API_KEYS"] = f"{KEY_A},{KEY_B}"
    env["PLANA3R_RATE_LIMIT_PER_MINUTE"] = "100000"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), str(HERE)])
    env.update(extra)
    return env


@dataclass
class ApiProcess:
    proc: subprocess.Popen
    url: str
    log: Path

    def stop(self) -> None:
        svc_helpers.stop_procs([self.proc])


def start_api(env: dict[str, str], log: Path, timeout: float = 60.0) -> ApiProcess:
    """`uvicorn --factory service.app:create_app` on a free loopback port; waits for /healthz."""
    port = free_port()
    env = {**env, "PLANA3R_BIND_HOST": "127.0.0.1"}
    proc = subprocess.Popen(
        api_argv("127.0.0.1", port, log_level="warning"),
        env=env,
        cwd=REPO,
        stdout=open(log, "ab"),  # noqa: SIM115  (the child owns it)
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc.poll() is not None:
            tail = log.read_text(errors="replace")[-3000:]
            raise RuntimeError(f"API exited with {proc.returncode}: {tail}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                return ApiProcess(proc, url, log)
        time.sleep(0.1)
    svc_helpers.stop_procs([proc])
    raise TimeoutError(f"API not up after {timeout} s")


def sigkill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)


def wait_until(pred: Any, timeout: float, what: str, interval: float = 0.05) -> Any:
    deadline = time.time() + timeout
    while time.time() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    raise TimeoutError(f"{what}: not reached in {timeout} s")


@contextlib.contextmanager
def workers(env: dict[str, str], log_dir: Path, n: int, conn: Any, *args: str) -> Iterator[list]:
    """`n` real `plana3r worker` processes; waits for their heartbeats; stops them after."""
    procs = [svc_helpers.start_worker(env, log_dir / f"worker-{k}.log", *args) for k in range(n)]
    try:
        svc_helpers.wait_workers(conn, n, timeout=120)
        yield procs
    finally:
        svc_helpers.stop_procs(procs)


def report(name: str, **values: Any) -> None:
    """Append a measured figure to the JSON-lines file named by PLANA3R_RELIABILITY_FIGURES (if set), the
    source of the numbers in docs/reliability.md; always echoed to stdout (`pytest -s` shows it)."""
    line = json.dumps({"figure": name, **values}, sort_keys=True)
    print(f"FIGURE {line}")
    path = os.environ.get("PLANA3R_RELIABILITY_FIGURES")
    if path:
        with open(path, "a") as f:
            f.write(line + "\n")


def record(conn: Any, job_id: str) -> dict[str, str]:
    return conn.hgetall(f"plana3r:job:{job_id}")
