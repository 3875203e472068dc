"""`PLANA3R_SUBMIT_THREADS`: how many submissions one API process validates and stores at once.

The submit work (JPEG checks, hashing, file writes, Redis) is CPU-bound under the GIL, so running several at
once in one process only adds lock contention (docs/benchmarks.md, AVX2 section: 172/189/155 -> 194/195/169
submissions/s in three interleaved rounds). The others wait on the event loop and are all answered: none
is refused or lost."""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from conftest import AUTH_A, make_settings
from fastapi.testclient import TestClient
from svc_helpers import intr, png_bytes

from service import routes_jobs
from service.app import create_app


def _post(client: TestClient, k: int):
    files = [("images", (f"v{j}.png", png_bytes(64, 48, (10 * k, 50, 9 * j)), "image/png")) for j in range(2)]
    return client.post("/v1/jobs", files=files, data={"intrinsics": json.dumps(intr())}, headers=AUTH_A)


def _max_parallel_submits(
    monkeypatch, redis_srv, data_dir, rconn, threads: int, n: int = 6
) -> tuple[int, list]:
    lock = threading.Lock()
    now = [0]
    peak = [0]
    real = routes_jobs._submit

    def counted(*args, **kw):
        with lock:
            now[0] += 1
            peak[0] = max(peak[0], now[0])
        try:
            time.sleep(0.15)  # long enough that concurrent requests overlap here if they are let in
            return real(*args, **kw)
        finally:
            with lock:
                now[0] -= 1

    monkeypatch.setattr(routes_jobs, "_submit", counted)
    rconn.flushdb()
    settings = make_settings(redis_srv, data_dir, submit_threads=threads)
    with TestClient(create_app(settings)) as client, ThreadPoolExecutor(n) as pool:
        responses = list(pool.map(lambda k: _post(client, k), range(n)))
    return peak[0], responses


@pytest.mark.parametrize("threads", [1, 3])
def test_submissions_handled_at_once_are_capped_and_all_answered(
    monkeypatch, redis_srv, data_dir, rconn, threads
):
    peak, responses = _max_parallel_submits(monkeypatch, redis_srv, data_dir, rconn, threads)
    assert [r.status_code for r in responses] == [202] * len(responses), [r.text for r in responses]
    assert len({r.json()["id"] for r in responses}) == len(responses)
    if threads == 1:
        assert peak == 1
    else:  # the cap is what limits: with more tokens the same requests do overlap
        assert 2 <= peak <= threads


def test_submit_threads_setting_is_validated():
    from pydantic import ValidationError

    from jobs.settings import Settings

    assert Settings().submit_threads == 1
    with pytest.raises(ValidationError):
        Settings(submit_threads=0)
