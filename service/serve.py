"""`plana3r serve`: everything on one machine, in one command.

It uses the Redis at PLANA3R_REDIS_URL when that is reachable, otherwise starts a private `redis-server`
(AOF on, data under `<data dir>/redis`, a free port on 127.0.0.1, a generated password kept in a 0600
config file); starts `--workers` worker processes and the API (uvicorn); prints the URL; and on Ctrl-C /
SIGTERM stops the API, the workers (warm shutdown, then kill) and the private Redis, in that order.

Supervision: any child that exits (the API, a worker, the private Redis) is restarted with exponential
backoff (0.5 s doubling to 30 s; reset once it has run for 30 s), logged with one line and counted in Redis
(`plana3r_supervisor_restarts_total{process}` in /metrics). While workers crash-loop (none alive and one
exited in the last minute), the API stays up: /readyz says not ready and why, and submissions get 503 +
Retry-After instead of waiting in a queue no worker will take.

Auth: PLANA3R_API_KEYS switches it on. Without keys the server runs with auth off, which is allowed only on
a loopback host (the default 127.0.0.1).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from service.processes import api_argv, free_port, metrics_env, redis_server_argv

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


BACKOFF_FIRST_S = 0.5
BACKOFF_MAX_S = 30.0
STABLE_S = 30.0  # a child that ran this long before exiting starts again from the first backoff
DEGRADED_WINDOW_S = 60.0


@dataclass
class Child:
    """One supervised process and its restart state."""

    kind: str  # "api", "worker" or "redis"
    label: str  # e.g. "worker 1"
    launch: Callable[[], subprocess.Popen]
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    quick_exits: int = 0
    restart_at: float | None = None

    def start(self) -> None:
        self.proc = self.launch()
        self.started_at = time.monotonic()
        self.restart_at = None

    def exited(self) -> bool:
        return self.proc is not None and self.proc.poll() is not None and self.restart_at is None

    def schedule_restart(self, now: float) -> float:
        """After an exit: when to start again (exponential backoff over quick successive exits)."""
        self.quick_exits = 0 if now - self.started_at >= STABLE_S else self.quick_exits + 1
        delay = min(BACKOFF_MAX_S, BACKOFF_FIRST_S * 2 ** max(0, self.quick_exits - 1))
        self.restart_at = now + delay
        return delay


class Supervisor:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.children: list[Child] = []
        self.redis_child: Child | None = None
        self.worker_exits: list[float] = []
        self.stopping = False
        self.env: dict[str, str] = {}
        self.store = None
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
        os.chmod(rdir, 0o700)
        port, password = free_port(), secrets.token_urlsafe(24)
        conf = rdir / "redis.conf"  # the password is not on the command line (ps shows argv to everyone)
        fd = os.open(conf, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(f"requirepass {password}\n")
        argv = redis_server_argv(port, rdir, logfile=rdir / "redis.log", config_file=conf)

        def launch() -> subprocess.Popen:
            return subprocess.Popen(argv, stdin=subprocess.DEVNULL, start_new_session=True)

        self.redis_child = Child("redis", "private redis-server", launch)
        try:
            self.redis_child.start()
        except FileNotFoundError:
            raise SystemExit(
                "plana3r serve: no Redis reachable and `redis-server` is not installed "
                "(apt-get install redis-server, or set PLANA3R_REDIS_URL)"
            ) from None
        url = f"redis://:{password}@127.0.0.1:{port}/0"
        deadline = time.time() + 15
        while not _redis_ok(url, 0.5):
            if self.redis_child.proc.poll() is not None or time.time() > deadline:
                raise SystemExit(
                    f"plana3r serve: private redis-server did not start (see {rdir / 'redis.log'})"
                )
            time.sleep(0.1)
        logger.info("private redis-server on port %d (AOF in %s, password in %s)", port, rdir, conf)
        return url

    def launch_worker(self) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "plana3r_cli", "worker", "--model", self.args.model]
        if self.args.checkpoint:
            cmd += ["--checkpoint", str(self.args.checkpoint)]
        p = subprocess.Popen(cmd, env=self.env, stdin=subprocess.DEVNULL, start_new_session=True)
        logger.info("worker started (pid %d)", p.pid)
        return p

    def launch_api(self) -> subprocess.Popen:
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
        env.update(metrics_env(self.data_dir, a.api_processes))
        self.env = env
        self.store = _store(env["PLANA3R_REDIS_URL"], settings.queue_prefix)

        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        try:
            for k in range(a.workers):
                self.children.append(Child("worker", f"worker {k}", self.launch_worker))
            api = Child("api", "API", self.launch_api)
            self.children.append(api)
            for child in self.children:
                child.start()
            if not self._wait_api(api):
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

    def _wait_api(self, api: Child) -> bool:
        import httpx

        host = "127.0.0.1" if self.args.host in ("0.0.0.0", "::") else self.args.host
        url = f"http://{host}:{self.args.port}/healthz"
        deadline = time.time() + 60
        while time.time() < deadline and not self.stopping:
            if api.proc is None or api.proc.poll() is not None:
                _say("plana3r serve: the API process exited during start-up", err=True)
                return False
            try:
                if httpx.get(url, timeout=1.0).status_code == 200:
                    return True
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        return False

    # ---- supervise
    def _monitor(self) -> int:
        supervised = [*([self.redis_child] if self.redis_child else []), *self.children]
        while not self.stopping:
            time.sleep(0.25)
            now = time.monotonic()
            for child in supervised:
                if self.stopping:
                    break
                if child.exited():
                    self._on_exit(child, now)
                elif child.restart_at is not None and now >= child.restart_at:
                    child.start()
                    logger.info("%s restarted (pid %d)", child.label, child.proc.pid)
            self._publish_degraded(now)
        return 0

    def _on_exit(self, child: Child, now: float) -> None:
        code = child.proc.returncode
        delay = child.schedule_restart(now)
        why = " (it could not start: model or extension)" if child.kind == "worker" and code == 3 else ""
        logger.warning("%s exited with %s%s; restarting it in %.1f s", child.label, code, why, delay)
        if child.kind == "worker":
            self.worker_exits = [t for t in self.worker_exits if now - t < DEGRADED_WINDOW_S] + [now]
        with contextlib.suppress(Exception):  # Redis itself may be what died
            self.store.count_restart(child.kind)

    def _publish_degraded(self, now: float) -> None:
        """Tell the API (through Redis) whether workers are crash-looping: none alive, one exited lately."""
        self.worker_exits = [t for t in self.worker_exits if now - t < DEGRADED_WINDOW_S]
        try:
            alive = any(w.get("ready") == "1" for w in self.store.live_workers())
            if self.worker_exits and not alive:
                reason = (
                    f"no worker is running: workers exited {len(self.worker_exits)} times in the last minute "
                    "and are being restarted"
                )
                self.store.set_degraded(reason, ttl_s=5.0)
            elif self.store.degraded():
                self.store.clear_degraded()
        except Exception as exc:  # Redis restarting: try again on the next pass
            logger.debug("supervisor: cannot publish state (%s)", exc)

    def _on_signal(self, signum: int, frame: object) -> None:
        if self.stopping:  # second Ctrl-C: do not wait for running jobs
            for child in self.children:
                if child.kind == "worker" and child.proc is not None and child.proc.poll() is None:
                    child.proc.kill()
        self.stopping = True

    # ---- stop
    def shutdown(self) -> None:
        self.stopping = True
        with contextlib.suppress(Exception):
            self.store.clear_degraded()
        for child in self.children:
            if child.kind == "api":
                _stop(child.proc, 10)
        workers = [c.proc for c in self.children if c.kind == "worker"]
        for p in workers:
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)  # RQ warm shutdown: finishes the current job
        for p in workers:
            _stop(p, 20)
        if self.redis_child is not None:
            _stop(self.redis_child.proc, 10)  # SIGTERM: Redis flushes the AOF and exits


def _store(url: str, prefix: str):
    import redis

    from jobs.store import JobStore

    conn = redis.Redis.from_url(url, decode_responses=True, socket_timeout=2, socket_connect_timeout=2)
    return JobStore(conn, prefix)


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
