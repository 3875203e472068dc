"""Command lines of the processes the service runs: a private redis-server and the API under uvicorn.

One place for them, used by `plana3r serve`, `plana3r bench service` and the tests' process fixtures.
"""

from __future__ import annotations

import shutil
import socket
import sys
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def redis_server_argv(
    port: int,
    data_dir: Path,
    *,
    appendfsync: str = "everysec",
    logfile: Path | None = None,
    config_file: Path | None = None,
) -> list[str]:
    """A loopback-only redis-server with AOF persistence (no RDB snapshots), never evicting keys.

    `config_file` (read first; the options below override it) is where a password goes: `requirepass` on
    the command line would be visible to every local user in `ps`."""
    argv = ["redis-server"] + ([str(config_file)] if config_file is not None else [])
    argv += ["--port", str(port), "--bind", "127.0.0.1", "--dir", str(data_dir)]
    argv += ["--appendonly", "yes", "--appendfsync", appendfsync, "--save", "", "--daemonize", "no"]
    argv += ["--maxmemory-policy", "noeviction", "--loglevel", "warning"]
    if logfile is not None:
        argv += ["--logfile", str(logfile)]
    return argv


HTTP_PROTOCOL = "service.http_protocol:HeaderTimeoutProtocol"


def api_argv(host: str, port: int, *, processes: int = 1, log_level: str | None = None) -> list[str]:
    """The API (service.app:create_app) under uvicorn, without access logs (the app counts requests).

    Slow clients: the HTTP protocol closes a connection whose request line and headers take longer than
    PLANA3R_HEADER_TIMEOUT_S; idle keep-alive connections close after PLANA3R_KEEP_ALIVE_S; and uvicorn
    answers 503 beyond PLANA3R_MAX_CONNECTIONS concurrent connections per process (the upload idle
    timeout is the app's own, in service.multipart)."""
    from jobs.settings import Settings

    s = Settings()
    argv = [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app"]
    argv += ["--host", host, "--port", str(port), "--workers", str(processes), "--no-access-log"]
    argv += ["--http", HTTP_PROTOCOL, "--timeout-keep-alive", str(s.keep_alive_s)]
    argv += ["--limit-concurrency", str(s.max_connections)]
    if log_level is not None:
        argv += ["--log-level", log_level]
    return argv


def metrics_env(data_dir: Path, processes: int) -> dict[str, str]:
    """Environment for prometheus-client's multiprocess mode: with several API processes, /metrics sums
    every process's counters (each process writes its own files into this fresh folder)."""
    if processes <= 1:
        return {}
    d = Path(data_dir) / "run" / "prometheus"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    return {"PROMETHEUS_MULTIPROC_DIR": str(d)}
