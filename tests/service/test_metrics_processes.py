"""With several API processes (`plana3r serve --api-workers 2`), every /metrics scrape shows the counts of
all of them together (prometheus-client multiprocess mode), not one process's share (issue 14.6)."""

from __future__ import annotations

import re
import subprocess

import httpx
from conftest import KEY_A, KEY_B
from svc_helpers import REPO, free_port, service_env, stop_procs, wait_http

from service.processes import api_argv, metrics_env


def test_two_api_processes_counts_add_up(redis_srv, data_dir, rconn, tmp_path):
    rconn.flushdb()
    port = free_port()
    menv = metrics_env(tmp_path, 2)
    env = service_env(redis_srv.url, data_dir, PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}", **menv)
    with open(tmp_path / "api.log", "wb") as log:
        proc = subprocess.Popen(
            api_argv("127.0.0.1", port, processes=2), env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT
        )
    try:
        base = f"http://127.0.0.1:{port}"
        wait_http(base + "/healthz", timeout=60)
        for _ in range(60):
            assert httpx.get(base + "/healthz", headers={"Connection": "close"}).status_code == 200
        pids = {p.name.split("_")[-1] for p in (tmp_path / "run" / "prometheus").glob("counter_*.db")}
        assert len(pids) == 2, pids  # both processes answered some of them
        pattern = r'plana3r_http_requests_total\{method="GET",route="/healthz",status="200"\} (\S+)'
        for _ in range(6):  # whichever process answers the scrape
            text = httpx.get(base + "/metrics", headers={"Connection": "close"}).text
            assert float(re.search(pattern, text).group(1)) >= 61  # the 60 above + wait_http's
    finally:
        stop_procs([proc])
