"""Slow and vanishing clients against a real API process (uvicorn + our HTTP protocol), over raw sockets:
half-sent headers and stalled uploads are closed within the documented time (issue 14.5), and a client
that drops mid-upload is counted as 499, not 500, with one log line (issue 14.4)."""

from __future__ import annotations

import re
import socket
import time

import httpx
import pytest
from conftest import KEY_A, KEY_B
from svc_helpers import free_port, png_bytes, service_env, start_api, stop_procs, wait_http

HEADER_S, IDLE_S = 2.0, 2.0


@pytest.fixture()
def api(redis_srv, data_dir, rconn, tmp_path):
    rconn.flushdb()
    port = free_port()
    env = service_env(
        redis_srv.url,
        data_dir,
        PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}",
        PLANA3R_HEADER_TIMEOUT_S=str(HEADER_S),
        PLANA3R_UPLOAD_IDLE_TIMEOUT_S=str(IDLE_S),
    )
    log = tmp_path / "api.log"
    proc = start_api(env, log, port)
    wait_http(f"http://127.0.0.1:{port}/healthz")
    yield port, log
    stop_procs([proc])


def _connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=30)
    s.settimeout(30)
    return s


def _read_until_closed(s: socket.socket) -> tuple[bytes, float]:
    t0, data = time.monotonic(), b""
    while chunk := s.recv(65536):
        data += chunk
    return data, time.monotonic() - t0


def _upload_head(port: int, body_len: int, boundary: str = "b0undary") -> bytes:
    return (
        f"POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {KEY_A}\r\n"
        f"Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: {body_len}\r\n\r\n"
    ).encode()


def _part_start(boundary: str = "b0undary") -> bytes:
    return (
        f'--{boundary}\r\nContent-Disposition: form-data; name="images"; filename="0.png"\r\n'
        "Content-Type: image/png\r\n\r\n"
    ).encode()


def test_half_sent_headers_are_closed_after_the_header_timeout(api):
    port, _ = api
    s = _connect(port)
    s.sendall(b"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nContent-Ty")  # ... and nothing more
    data, waited = _read_until_closed(s)
    assert data.startswith(b"HTTP/1.1 408"), data
    assert HEADER_S - 0.5 <= waited <= HEADER_S + 3, waited
    print(f"\nhalf-sent headers closed after {waited:.2f} s (PLANA3R_HEADER_TIMEOUT_S={HEADER_S:g})")
    # a keep-alive connection that starts a second request and stalls in its headers is closed the same way
    s = _connect(port)
    s.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\nGET /healthz HTTP/1.1\r\nHo")
    data, waited = _read_until_closed(s)
    assert data.startswith(b"HTTP/1.1 200") and b"HTTP/1.1 408" in data, data
    assert waited <= HEADER_S + 3, waited


def test_stalled_upload_is_closed_after_the_idle_timeout(api):
    port, _ = api
    s = _connect(port)
    body = _part_start() + png_bytes()[:40]
    s.sendall(_upload_head(port, len(body) + 100_000) + body)  # promises 100 kB more, sends nothing
    data, waited = _read_until_closed(s)
    assert data.startswith(b"HTTP/1.1 408"), data
    assert b"request-timeout" in data and b"no data for 2 s" in data, data
    assert IDLE_S - 0.5 <= waited <= IDLE_S + 3, waited
    print(f"\nstalled upload closed after {waited:.2f} s (PLANA3R_UPLOAD_IDLE_TIMEOUT_S={IDLE_S:g})")
    metrics = httpx.get(f"http://127.0.0.1:{port}/metrics").text
    assert 'route="/v1/jobs",status="408"} 1.0' in metrics


def test_client_dropping_mid_upload_is_a_499_with_one_log_line(api):
    port, log = api
    for _ in range(3):
        s = _connect(port)
        body = _part_start() + png_bytes()
        s.sendall(_upload_head(port, len(body) + 50_000) + body)
        time.sleep(0.3)
        s.close()  # gone mid-upload
    time.sleep(1.0)
    metrics = httpx.get(f"http://127.0.0.1:{port}/metrics").text
    counts = dict(
        re.findall(
            r'plana3r_http_requests_total\{method="POST",route="/v1/jobs",status="(\d+)"\} (\S+)', metrics
        )
    )
    assert counts == {"499": "3.0"}, counts
    text = log.read_text()
    assert "Traceback" not in text
    assert text.count("client closed the connection during POST /v1/jobs") == 3
