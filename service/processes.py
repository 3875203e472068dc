"""Command lines of the processes the service runs: a private redis-server and the API under uvicorn.

One place for them, used by `plana3r serve`, `plana3r bench service` and the tests' process fixtures.
"""

from __future__ import annotations

import socket
import sys
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def redis_server_argv(
    port: int, data_dir: Path, *, appendfsync: str = "everysec", logfile: Path | None = None
) -> list[str]:
    """A loopback-only redis-server with AOF persistence (no RDB snapshots), never evicting keys."""
    argv = ["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--dir", str(data_dir)]
    argv += ["--appendonly", "yes", "--appendfsync", appendfsync, "--save", "", "--daemonize", "no"]
    argv += ["--maxmemory-policy", "noeviction", "--loglevel", "warning"]
    if logfile is not None:
        argv += ["--logfile", str(logfile)]
    return argv


def api_argv(host: str, port: int, *, processes: int = 1, log_level: str | None = None) -> list[str]:
    """The API (service.app:create_app) under uvicorn, without access logs (the app counts requests)."""
    argv = [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app"]
    argv += ["--host", host, "--port", str(port), "--workers", str(processes), "--no-access-log"]
    if log_level is not None:
        argv += ["--log-level", log_level]
    return argv
