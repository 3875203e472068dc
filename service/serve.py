"""`plana3r serve`: everything on one machine, in one command.

It uses the Redis at PLANA3R_REDIS_URL when that is reachable, otherwise starts a private `redis-server`
(AOF on, data under `<data dir>/redis`, a free port on 127.0.0.1); starts `--workers` worker processes and
the API (uvicorn); prints the URL; restarts a worker that dies; and on Ctrl-C / SIGTERM stops the API, the
workers (warm shutdown, then kill) and the private Redis, in that order.

Auth: PLANA3R_API_KEYS switches it on. Without keys the server runs with auth off, which is allowed only on
a loopback host (the default 127.0.0.1).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from service.processes import api_argv, free_port, redis_server_argv

logger = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--model", default="tiny", help="model the workers load (default tiny)")
    parser.add_argument("--checkpoint", type=Path, default=None, help="checkpoint for a non-embedded model")
    parser.add_argument(
        "--data-dir", type=Path, default=None, help="result store (default PLANA3R_DATA_DIR or ./data)"
    )
    parser.add_argument(
        "--api-processes",
        "--api-workers",
        dest="api_processes",
        type=int,
        default=1,
        help="API (uvicorn) processes (default 1; 2 uses both cores of a 2-core machine for uploads)",
    )


def _port_in_use(host: str, port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def _redis_ok(url: str, timeout: float = 1.0) -> bool:
    import redis

    try:
        conn = redis.Redis.from_url(url, socket_connect_timeout=timeout, socket_timeout=timeout)
        ok = bool(conn.ping())
        conn.close()
        return ok
    except Exception:
        return False


class Supervisor:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.redis_proc: subprocess.Popen | None = None
        self.api_proc: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen | None] = []
        self.restarts: list[float] = []
        self.stopping = False
        self.env: dict[str, str] = {}
        self.data_dir = Path(args.data_dir or os.environ.get("PLANA3R_DATA_DIR") or "data").resolve()

    # ---- start
    def start_redis(self) -> str:
        url = os.environ.get("PLANA3R_REDIS_URL")
        if url and _redis_ok(url):
            logger.info("using the Redis at PLANA3R_REDIS_URL")
            return url
        if url:
            logger.warning("PLANA3R_REDIS_URL is set but unreachable; starting a private redis-server")
        rdir = self.data_dir / "redis"
        rdir.mkdir(parents=True, exist_ok=True)
        port = free_port()
        try:
            self.redis_proc = subprocess.Popen(
                redis_server_argv(port, rdir, logfile=rdir / "redis.log"),
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )
        except FileNotFoundError:
            raise SystemExit(
                "plana3r serve: no Redis reachable and `redis-server` is not installed "
                "(apt-get install redis-server, or set PLANA3R_REDIS_URL)"
            ) from None
        url = f"redis://127.0.0.1:{port}/0"
        deadline = time.time() + 15
        while not _redis_ok(url, 0.5):
            if self.redis_proc.poll() is not None or time.time() > deadline:
                raise SystemExit(
                    f"plana3r serve: private redis-server did not start (see {rdir / 'redis.log'})"
                )
            time.sleep(0.1)
        logger.info("private redis-server on port %d (AOF in %s)", port, rdir)
        return url

    def start_worker(self, k: int) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "plana3r_core.cli", "worker", "--model", self.args.model]
        if self.args.checkpoint:
            cmd += ["--checkpoint", str(self.args.checkpoint)]
        p = subprocess.Popen(cmd, env=self.env, stdin=subprocess.DEVNULL, start_new_session=True)
        logger.info("worker %d started (pid %d)", k, p.pid)
        return p

    def start_api(self) -> subprocess.Popen:
        cmd = api_argv(self.args.host, self.args.port, processes=self.args.api_processes)
        cmd += ["--timeout-graceful-shutdown", "5"]
        return subprocess.Popen(cmd, env=self.env, stdin=subprocess.DEVNULL, start_new_session=True)

    def run(self) -> int:
        from jobs.settings import Settings

        a = self.args
        env = dict(os.environ)
        env.update(
            {"PLANA3R_DATA_DIR": str(self.data_dir), "PLANA3R_MODEL": a.model, "PLANA3R_BIND_HOST": a.host}
        )
        env.setdefault("PLANA3R_MODELS", a.model)
        try:
            settings = Settings(**{"data_dir": self.data_dir, "bind_host": a.host})
            settings.check_auth_binding()
        except ValueError as exc:
            _say(f"plana3r serve: {exc}", err=True)
            return 2
        if _port_in_use(a.host, a.port):
            _say(f"plana3r serve: {a.host}:{a.port} is already in use (pick another --port)", err=True)
            return 2
        self.data_dir.mkdir(parents=True, exist_ok=True)
        env["PLANA3R_REDIS_URL"] = self.start_redis()
        self.env = env

        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        try:
            self.workers = [self.start_worker(k) for k in range(a.workers)]
            self.api_proc = self.start_api()
            if not self._wait_api():
                return 1
            shown = "localhost" if a.host in ("127.0.0.1", "::1") else a.host
            auth = "on" if settings.auth_enabled else "off (loopback)"
            _say(
                f"Plana3R is running at http://{shown}:{a.port}/  (API docs /docs, {a.workers} worker(s), "
                f"model {a.model}, auth {auth}, data {self.data_dir}). Ctrl-C stops it."
            )
            return self._monitor()
        finally:
            self.shutdown()

    def _wait_api(self) -> bool:
        import httpx

        host = "127.0.0.1" if self.args.host in ("0.0.0.0", "::") else self.args.host
        url = f"http://{host}:{self.args.port}/healthz"
        deadline = time.time() + 60
        while time.time() < deadline and not self.stopping:
            if self.api_proc is None or self.api_proc.poll() is not None:
                _say("plana3r serve: the API process exited during start-up", err=True)
                return False
            try:
                if httpx.get(url, timeout=1.0).status_code == 200:
                    return True
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        return False

    def _monitor(self) -> int:
        while not self.stopping:
            time.sleep(0.5)
            if self.api_proc is not None and self.api_proc.poll() is not None:
                logger.error("the API process exited (%s); stopping", self.api_proc.returncode)
                return 1
            if self.redis_proc is not None and self.redis_proc.poll() is not None:
                logger.error("the private redis-server exited; stopping")
                return 1
            for k, p in enumerate(self.workers):
                if p is not None and p.poll() is not None and not self.stopping:
                    code = p.returncode
                    if code == 3:
                        logger.error("worker %d could not start (model or extension); stopping", k)
                        return 1
                    now = time.time()
                    self.restarts = [t for t in self.restarts if now - t < 60] + [now]
                    if len(self.restarts) > 5:
                        logger.error(
                            "workers keep dying (%d restarts in a minute); stopping", len(self.restarts)
                        )
                        return 1
                    logger.warning("worker %d exited with %s; restarting it", k, code)
                    self.workers[k] = self.start_worker(k)
        return 0

    def _on_signal(self, signum: int, frame: object) -> None:
        if self.stopping:  # second Ctrl-C: do not wait for running jobs
            for p in self.workers:
                if p is not None and p.poll() is None:
                    p.kill()
        self.stopping = True

    # ---- stop
    def shutdown(self) -> None:
        self.stopping = True
        _stop(self.api_proc, 10)
        for p in self.workers:
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)  # RQ warm shutdown: finishes the current job
        for p in self.workers:
            _stop(p, 20)
        _stop(self.redis_proc, 10)  # SIGTERM: Redis flushes the AOF and exits


def _say(msg: str, err: bool = False) -> None:
    print(msg, file=sys.stderr if err else sys.stdout, flush=True)


def _stop(p: subprocess.Popen | None, grace: float) -> None:
    if p is None or p.poll() is not None:
        return
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(grace)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)


def run(args: argparse.Namespace) -> int:
    if args.log_level.upper() != "DEBUG":
        logging.getLogger("httpx").setLevel(logging.WARNING)  # the start-up health polls
    return Supervisor(args).run()
