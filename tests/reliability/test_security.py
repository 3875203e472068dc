"""Security: job isolation between API keys, no leaks of paths or tracebacks, path traversal on the artifact
routes, and oversize uploads cut off while they stream in.

In-process checks use the real app (TestClient + private Redis) and the real worker job function run inline
(so a job really succeeds and has artifacts); traversal and upload cut-off use a real uvicorn process over
TCP, where request paths are sent byte for byte (no client-side normalisation of `..`).
"""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from rel_helpers import (
    AUTH_A,
    AUTH_B,
    KEY_A,
    assert_no_leak,
    assert_problem,
    intr,
    make_settings,
    png_bytes,
    report,
    run_inline,
    stack_env,
    start_api,
    submit,
)

from service.app import create_app
from worker.backends import SimulatedBackend

VIEW_NAMES = ("segmentation", "labels", "depth", "normal")


def job_routes(job_id: str) -> list[tuple[str, str]]:
    base = f"/v1/jobs/{job_id}"
    routes = [("GET", base), ("GET", f"{base}/result"), ("GET", f"{base}/scene.glb")]
    routes += [("GET", f"{base}/primitives.ply")]
    routes += [("GET", f"{base}/views/{k}/{n}.png") for k in (0, 1) for n in VIEW_NAMES]
    routes += [("DELETE", base)]  # last: for the owner it deletes
    return routes


def _succeeded_job(client, settings) -> str:
    r = submit(client, AUTH_A)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    assert run_inline(settings, job_id)["status"] == "succeeded"
    body = client.get(f"/v1/jobs/{job_id}", headers=AUTH_A).json()
    assert body["status"] == "succeeded", body
    return job_id


def test_other_keys_job_is_404_on_every_route(client, settings, data_dir):
    done = _succeeded_job(client, settings)
    queued = submit(client, AUTH_A).json()["id"]
    never = "A" * 24  # a well-formed id that does not exist
    for job_id in (done, queued):
        for method, path in job_routes(job_id):
            r = client.request(method, path, headers=AUTH_B)
            body = assert_problem(r, 404)
            ref = assert_problem(client.request(method, path.replace(job_id, never), headers=AUTH_B), 404)
            # the answer for someone else's job is the answer for no job at all (no existence oracle)
            assert (body["type"], body["title"], body["detail"]) == (ref["type"], ref["title"], ref["detail"])
            assert job_id not in r.text.replace(path, "")
            # no key / a wrong key: 401, never a hint about the job
            assert_problem(client.request(method, path), 401)
            assert_problem(client.request(method, path, headers={"Authorization": "Bearer x" * 3}), 401)
        assert job_id not in client.get("/v1/jobs", headers=AUTH_B).text
    # B's DELETE changed nothing; the owner still sees everything
    for method, path in job_routes(done)[:-1]:
        assert client.request(method, path, headers=AUTH_A).status_code == 200, path
    assert client.get(f"/v1/jobs/{queued}", headers=AUTH_A).json()["status"] == "queued"
    assert (data_dir / "jobs" / done / "artifacts" / "scene.glb").is_file()
    # owner-only delete works and then it is 404 for the owner as well
    assert client.delete(f"/v1/jobs/{done}", headers=AUTH_A).status_code == 204
    assert_problem(client.get(f"/v1/jobs/{done}", headers=AUTH_A), 404)
    assert not (data_dir / "jobs" / done).exists()


def test_idempotency_keys_are_per_api_key(client):
    files = [("images", (f"{k}.png", png_bytes(), "image/png")) for k in range(2)]
    data = {"intrinsics": json.dumps(intr())}
    a = client.post("/v1/jobs", files=files, data=data, headers={**AUTH_A, "Idempotency-Key": "same"})
    b = client.post("/v1/jobs", files=files, data=data, headers={**AUTH_B, "Idempotency-Key": "same"})
    assert a.status_code == b.status_code == 202
    assert a.json()["id"] != b.json()["id"]  # B never gets A's job back through a shared key


class PathError(Exception):
    pass


class LeakyBackend(SimulatedBackend):
    """Fails in `decode` with messages full of server paths, multi-line, like real library errors do."""

    def reconstruct(self, images, intrinsics, options, progress, intrinsics_source=None):
        progress("preprocess", 0.0)
        progress("decode", 0.0)
        raise FileNotFoundError(2, "No such file or directory", "/srv/plana3r/secret/weights.safetensors")


class LeakyBackend2(SimulatedBackend):
    def reconstruct(self, images, intrinsics, options, progress, intrinsics_source=None):
        progress("merge", 0.0)
        raise PathError('bad value\n  File "/work/main/plana3r_core/planes/merge.py", line 10\nC:\\temp\\x')


@pytest.mark.parametrize("backend_cls", [LeakyBackend, LeakyBackend2])
def test_failed_job_error_has_no_paths_or_traceback(client, settings, backend_cls):
    job_id = submit(client).json()["id"]
    backend = backend_cls()
    backend.start("tiny", None, "cpu")
    with pytest.raises(Exception):  # noqa: B017  (the job function re-raises, for RQ's failed registry)
        run_inline(settings, job_id, backend)
    r = client.get(f"/v1/jobs/{job_id}", headers=AUTH_A)
    body = r.json()
    assert body["status"] == "failed"
    err = body["error"]
    assert err["type"].endswith("/job-failed") and err["detail"]
    assert_no_leak(r.text, "/srv/", "secret", "C:\\", "line 10")
    for path in ("result", "scene.glb", "views/0/depth.png"):
        assert_problem(client.get(f"/v1/jobs/{job_id}/{path}", headers=AUTH_A), 409)


def test_no_route_leaks_paths_or_tracebacks(client, settings, data_dir):
    """Every route, with good and bad input, and with an internal failure (the API's Redis gone)."""
    done = _succeeded_job(client, settings)
    openapi = client.get("/openapi.json").json()
    bad_values = {"job_id": ["A" * 24, "x", "%00", "../../etc", done], "k": ["-1", "99", "x"], "name": ["a"]}
    seen = 0
    for template, methods in openapi["paths"].items():
        for method in methods:
            paths = {template.replace("{job_id}", done).replace("{k}", "0").replace("{name}", "depth.png")}
            for var, values in bad_values.items():
                if "{" + var + "}" in template:
                    for v in values:
                        p = template.replace("{" + var + "}", v)
                        p = p.replace("{job_id}", done).replace("{k}", "0").replace("{name}", "depth.png")
                        paths.add(p)
            for p in sorted(paths):
                if method == "delete" and done in p:
                    continue
                for headers in (AUTH_A, AUTH_B, {}):
                    r = client.request(method.upper(), p, headers=headers)
                    seen += 1
                    ctype = r.headers.get("content-type", "")
                    assert_no_leak(r.text if "json" in ctype else "", str(data_dir))
                    if p == "/readyz":  # documented 503 with a Ready body while no worker runs
                        assert r.status_code in (200, 503) and "ready" in r.json()
                        continue
                    assert r.status_code < 500, (method, p, r.status_code, r.text[:300])
                    if r.status_code >= 400:
                        assert_problem(r)
    assert seen > 100
    report("routes_leak_scan", requests=seen)


def test_internal_errors_are_problem_json_without_traceback(redis_srv, data_dir):
    """With Redis unreachable, every Redis-backed route answers a problem body with no internals."""
    s = make_settings(redis_srv, data_dir)
    s = s.model_copy(update={"redis_url": "redis://127.0.0.1:9/0"})  # nothing listens on port 9
    with TestClient(create_app(s), raise_server_exceptions=False) as c:
        for method, path in [("GET", "/v1/jobs"), ("GET", "/v1/jobs/" + "A" * 24), ("POST", "/v1/jobs")]:
            kw = {}
            if method == "POST":
                kw = {
                    "files": [("images", (f"{k}.png", png_bytes(), "image/png")) for k in range(2)],
                    "data": {"intrinsics": json.dumps(intr())},
                }
            r = c.request(method, path, headers=AUTH_A, **kw)
            body = assert_problem(r, 503)  # a dependency outage: "retry later", not a server bug
            assert body["type"].endswith("/service-unavailable") and int(r.headers["retry-after"]) >= 1
            assert_no_leak(r.text, "127.0.0.1:9", "ConnectionError", "redis")
            assert "detail" in body
        r = c.get("/readyz")
        assert r.status_code == 503 and r.json()["redis"] is False
        assert_no_leak(r.text, "127.0.0.1:9")


# ---------------------------------------------------------------- over real TCP


@pytest.fixture(scope="module")
def live(redis_srv, data_dir, tmp_path_factory):
    """A real API process with small upload limits (1 MiB per image, 2 images: 3 MiB per request)."""
    log = tmp_path_factory.mktemp("logs") / "api.log"
    env = stack_env(redis_srv.url, data_dir, PLANA3R_MAX_IMAGE_BYTES=str(1024 * 1024), PLANA3R_MAX_IMAGES="2")
    api = start_api(env, log)
    yield api
    api.stop()


def _raw_get(url: str, path: str, headers: dict[str, str]) -> tuple[int, dict[str, str], bytes]:
    host, port = url.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    try:
        conn.putrequest("GET", path, skip_accept_encoding=True)  # the path goes out exactly as written
        for k, v in headers.items():
            conn.putheader(k, v)
        conn.endheaders()
        resp = conn.getresponse()
        return resp.status, {k.lower(): v for k, v in resp.getheaders()}, resp.read()
    finally:
        conn.close()


TRAVERSALS = [
    "{job}/views/0/../../inputs/0.png",
    "{job}/views/0/..%2F..%2Finputs%2F0.png",
    "{job}/views/0/%2e%2e%2f%2e%2e%2finputs%2f0.png",
    "{job}/views/0/%252e%252e%252finputs%252f0.png",
    "{job}/views/0/..\\..\\inputs\\0.png",
    "{job}/views/..%2F..%2Finputs/0.png",
    "{job}/views/0%2F..%2F..%2Finputs/depth.png",
    "{job}/views/0/depth.png%00.txt",
    "{job}/views/0/depth.png/../../../inputs/request.json",
    "{job}/../{job}/inputs/request.json",
    "{job}%2F..%2F..%2F..%2Fpyproject.toml/result",
    "..%2F..%2F..%2F..%2Fetc%2Fpasswd/result",
    "../../../../etc/passwd",
    "%2e%2e/%2e%2e/pyproject.toml",
    "{job}/inputs/0.png",
    "{job}/inputs/request.json",
    "{job}/artifacts/result.json",
    "{job}/result/../inputs/0.png",
    "{job}/scene.glb/..%2F..%2Finputs%2F0.png",
]
STATIC_TRAVERSALS = [
    "/static/../pyproject.toml",
    "/static/..%2F..%2Fpyproject.toml",
    "/static/%2e%2e/%2e%2e/service/settings.py",
    "/static/%2e%2e%2f%2e%2e%2fservice%2fsettings.py",
    "/static/....//....//pyproject.toml",
    "/static/vendor/../../settings.py",
    "/static/..\\..\\pyproject.toml",
    "/%2e%2e/pyproject.toml",
]
SECRETS = (b"\x89PNG", b"intrinsics", b"[build-system]", b"root:", b"BaseSettings", b"pydantic")


def test_artifact_routes_reject_traversal(live, client, settings, data_dir):
    job = _succeeded_job(client, settings)
    assert (data_dir / "jobs" / job / "inputs" / "0.png").is_file()
    checked = 0
    for t in TRAVERSALS:
        path = "/v1/jobs/" + t.replace("{job}", job)
        status, headers, body = _raw_get(live.url, path, {"Authorization": f"Bearer {KEY_A}"})
        checked += 1
        assert status in (400, 404, 405, 409, 422), (path, status, body[:200])
        assert headers.get("content-type", "").startswith("application/problem+json"), (path, headers)
        for s in SECRETS:
            assert s not in body, (path, s, body[:200])
        assert_no_leak(body.decode("utf-8", "replace"), str(data_dir))
    for path in STATIC_TRAVERSALS:
        status, headers, body = _raw_get(live.url, path, {})
        checked += 1
        assert status in (400, 404, 405), (path, status, body[:200])
        for s in SECRETS:
            assert s not in body, (path, s, body[:200])
    # the legitimate artifact is served (positive control)
    status, headers, body = _raw_get(live.url, f"/v1/jobs/{job}/views/0/depth.png", AUTH_A)
    assert status == 200 and body.startswith(b"\x89PNG")
    assert checked == len(TRAVERSALS) + len(STATIC_TRAVERSALS)


def _stream_upload(url: str, total: int, declared: int | None, chunk: int = 64 * 1024) -> dict:
    """Send a multipart body of `total` bytes (chunked unless `declared` is given) while a reader thread
    waits for the answer; report how much had been sent when it came, and the answer itself."""
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=30)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 64 * 1024)
    state: dict = {"sent": 0, "sent_at_answer": None, "answer": b""}

    def reader() -> None:
        buf = b""
        try:
            while b"\r\n\r\n" not in buf:
                part = sock.recv(65536)
                if not part:
                    break
                if state["sent_at_answer"] is None:
                    state["sent_at_answer"] = state["sent"]
                buf += part
            sock.settimeout(2)
            while True:
                part = sock.recv(65536)
                if not part:
                    break
                buf += part
        except OSError:
            pass
        state["answer"] = buf

    t = threading.Thread(target=reader, daemon=True)
    head = (
        "POST /v1/jobs HTTP/1.1\r\nHost: x\r\n"
        f"Authorization: Bearer {KEY_A}\r\n"
        "Content-Type: multipart/form-data; boundary=BOUNDARY\r\n"
        + (f"Content-Length: {declared}\r\n" if declared is not None else "Transfer-Encoding: chunked\r\n")
        + "\r\n"
    ).encode()
    sock.sendall(head)
    t.start()
    preamble = b'--BOUNDARY\r\nContent-Disposition: form-data; name="images"; filename="a.png"\r\n\r\n'
    block = b"\0" * chunk
    started = time.perf_counter()
    try:
        first = True
        while state["sent"] < total and state["sent_at_answer"] is None:
            data = (preamble + block) if first else block
            first = False
            frame = data if declared is not None else (f"{len(data):x}\r\n".encode() + data + b"\r\n")
            sock.sendall(frame)
            state["sent"] += len(data)
    except OSError as exc:  # the server closed the connection on us: it stopped reading
        state["send_error"] = type(exc).__name__
    t.join(15)
    state["seconds"] = time.perf_counter() - started
    sock.close()
    return state


def _status(answer: bytes) -> int:
    return int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/1.1 ") else 0


def _kernel_buffers() -> int:
    """The most a loopback connection can hold in flight: receive + send buffer maxima."""
    total = 0
    for name in ("tcp_rmem", "tcp_wmem"):
        total += int(Path(f"/proc/sys/net/ipv4/{name}").read_text().split()[2])
    return total


def test_oversize_upload_cut_off_without_reading_it_whole(live):
    cap = 2 * 1024 * 1024 + 1024 * 1024  # max_images * max_image_bytes + 1 MiB
    # declared too large: refused from the headers, before a single body byte
    st = _stream_upload(live.url, total=0, declared=10 * 1024**3)
    assert _status(st["answer"]) == 413, st["answer"][:300]
    assert b"problem+json" in st["answer"].lower()
    # no length given: 400 MiB offered, cut off once the cap is passed. What the client could push is the
    # cap plus what the kernel's socket buffers hold (loopback autotunes them up to tcp_rmem/tcp_wmem max).
    offered = 400 * 1024 * 1024
    st = _stream_upload(live.url, total=offered, declared=None)
    assert _status(st["answer"]) == 413, st["answer"][:300]
    assert b"payload-too-large" in st["answer"]
    bound = cap + _kernel_buffers() + 1024 * 1024
    assert st["sent"] < bound < offered, (st, bound)  # the API stopped reading and closed the connection
    report(
        "upload_cutoff",
        cap_bytes=cap,
        offered_bytes=offered,
        client_bytes_pushed_when_answered=st["sent_at_answer"],
        client_bytes_pushed_total=st["sent"],
        bound_cap_plus_kernel_buffers=bound,
        seconds=round(st["seconds"], 3),
    )
