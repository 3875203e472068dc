"""`plana3r bench service [--json FILE]`: the service's own cost, without the model.

Starts a private redis-server, the API (uvicorn, real HTTP on loopback) and workers running the simulated
backend (no model: the worker's compute is a few milliseconds of artifact writing), then measures

1. baseline: GET /healthz latency (the cheapest request this server answers), same run, same client;
2. submit: POST /v1/jobs with two 640x480 JPEGs + intrinsics, at a fixed client concurrency, with no
   worker consuming (the API alone): latency p50/p95 and submissions per second. With `--api-processes N`
   (default 2) each API process listens on its own port and the client threads are spread evenly over
   them, as a round-robin load balancer in front of N replicas would (`--shared-socket`: one port shared
   by `uvicorn --workers N`, as `plana3r serve --api-workers N` runs it);
3. overhead: jobs submitted one at a time with the workers running; for each job
   end-to-end = (POST sent -> job record finished_at) and overhead = end-to-end - compute_ms (the time the
   worker spent inside the backend), p50/p95.

The client runs on the same machine (on a 2-core machine, on the same 2 cores as the server), so it is kept
cheap: each client thread holds one keep-alive HTTP/1.1 connection (`http.client`), and the multipart body
is encoded once (by httpx's encoder, the same bytes `httpx` would send) and then sent whole with every POST.
Every request is still a complete upload: the server receives, parses, validates, stores and queues all of
it and creates a new job each time (no Idempotency-Key); the client reads every response and counts any
status other than 202 as an error.

Goals (issue 6): overhead <= 50 ms p50, >= 200 submissions/s on 2 cores.
"""

from __future__ import annotations

import argparse
import http.client
import io
import json
import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.machine import header_line, machine_info
from service.processes import api_argv, free_port, redis_server_argv

GOAL_OVERHEAD_P50_MS = 50.0
GOAL_SUBMISSIONS_PER_S = 200.0
API_KEY = "bench-key-0123456789abcdef"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    parser.add_argument("--submissions", type=int, default=600, help="POSTs in the throughput phase")
    parser.add_argument("--concurrency", type=int, default=8, help="client threads in the throughput phase")
    parser.add_argument("--jobs", type=int, default=100, help="jobs in the overhead phase")
    parser.add_argument("--workers", type=int, default=2, help="worker processes in the overhead phase")
    parser.add_argument(
        "--api-processes",
        "--api-workers",
        dest="api_processes",
        type=int,
        default=2,
        help="API (uvicorn) processes (default 2: one per core of a 2-core machine)",
    )
    parser.add_argument(
        "--profile",
        type=Path,
        default=None,
        help="folder: sample the API processes with py-spy during the submit phase and print where their "
        "CPU goes (py-spy must be installed; raw stacks are written there)",
    )
    parser.add_argument(
        "--shared-socket",
        action="store_true",
        help="run the API processes as `uvicorn --workers N` on one port (as `plana3r serve` does) instead "
        "of one port each with the client threads spread evenly over them",
    )


class RawClient:
    """One keep-alive HTTP/1.1 connection sending pre-encoded requests (far cheaper per request than httpx,
    which matters when the client shares the server's cores)."""

    def __init__(self, port: int, timeout: float = 60.0):
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)

    def post(self, path: str, body: bytes, headers: dict[str, str]) -> tuple[int, bytes]:
        # a bytes body goes out in the same send() as the headers (no Nagle/delayed-ACK stall)
        self.conn.request("POST", path, body=body, headers=headers)
        resp = self.conn.getresponse()
        return resp.status, resp.read()

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def encode_submission(images: list[bytes], intrinsics: str, api_key: str) -> tuple[bytes, dict[str, str]]:
    """The multipart body and headers of one POST /v1/jobs, encoded by httpx once."""
    import httpx

    files = [("images", (f"v{k}.jpg", b, "image/jpeg")) for k, b in enumerate(images)]
    req = httpx.Request("POST", "http://bench/v1/jobs", files=files, data={"intrinsics": intrinsics})
    body = req.read()
    headers = {
        "Content-Type": req.headers["content-type"],
        "Content-Length": str(len(body)),
        "Authorization": f"Bearer {api_key}",
    }
    return body, headers


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    i = min(len(xs) - 1, max(0, int(round(q / 100.0 * (len(xs) - 1)))))
    return xs[i]


def _cpu_s(pids: list[int]) -> float:
    """utime + stime of these processes and their children so far (Linux /proc), in seconds."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    seen = set()
    todo = list(pids)
    while todo:
        pid = todo.pop()
        if pid in seen:
            continue
        seen.add(pid)
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
            children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
            todo += [int(c) for c in children]
        except (OSError, ValueError, IndexError):
            continue
    return total


def _jpeg(seed: int) -> bytes:
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(seed)
    base = np.linspace(0, 255, 640 * 480 * 3).reshape(480, 640, 3)
    img = (base + rng.normal(0, 12, base.shape)).clip(0, 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


class Stack:
    """redis-server + API + workers, all private to this run."""

    def __init__(self, root: Path, api_processes: int, shared_socket: bool = False):
        self.root = root
        self.redis_port = free_port()
        # one port per API process (clients spread evenly over them, as a round-robin load balancer
        # would), or one port shared by `uvicorn --workers N` (the kernel hands each new connection to
        # whichever process accepts first: with a few keep-alive connections the split is often 6:2)
        self.shared_socket = shared_socket
        self.api_ports = [free_port() for _ in range(1 if shared_socket else api_processes)]
        self.api_port = self.api_ports[0]
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("PLANA3R_")}
        self.env.update(
            {
                "PLANA3R_REDIS_URL": f"redis://127.0.0.1:{self.redis_port}/0",
                "PLANA3R_DATA_DIR": str(root / "data"),
                "PLANA3R_PIPELINE": "worker.backends:SimulatedBackend",
                "PLANA3R_API_KEYS": API_KEY,
                "PLANA3R_RATE_LIMIT_PER_MINUTE": "1000000",
                "PLANA3R_MAX_QUEUE_LENGTH": "1000000",
            }
        )
        self.api_processes = api_processes

    def start(self) -> None:
        import httpx

        (self.root / "redis").mkdir(parents=True)
        self.procs.append(
            subprocess.Popen(
                redis_server_argv(self.redis_port, self.root / "redis"),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        per_port = self.api_processes if self.shared_socket else 1
        for port in self.api_ports:
            self.procs.append(
                subprocess.Popen(
                    api_argv("127.0.0.1", port, processes=per_port, log_level="warning"),
                    env=self.env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        deadline = time.time() + 60
        for port in self.api_ports:
            while True:
                try:
                    if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.time() > deadline:
                    raise RuntimeError("the API did not start")
                time.sleep(0.2)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}"

    def start_workers(self, n: int) -> None:
        import httpx

        for _ in range(n):
            self.workers.append(
                subprocess.Popen(
                    [sys.executable, "-m", "plana3r_cli", "worker", "--log-level", "WARNING"],
                    env=self.env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        deadline = time.time() + 120
        while httpx.get(f"{self.url}/readyz").json().get("workers", 0) < n:
            if time.time() > deadline:
                raise RuntimeError("workers did not start")
            time.sleep(0.2)

    def stop(self) -> None:
        for p in self.workers + self.procs[::-1]:
            if p.poll() is None:
                p.terminate()
        for p in self.workers + self.procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()


@dataclass
class _Submissions:
    """The submit phase: POST latencies and the CPU both sides spent on them."""

    latency_ms: list[float]
    errors: int
    per_s: float
    server_cpu_ms: float  # per submission, redis-server + the API processes
    client_cpu_ms: float  # per submission, this process
    profile: dict | None


@dataclass
class _Jobs:
    """The overhead phase: jobs one at a time, through the workers."""

    end_to_end_ms: list[float] = field(default_factory=list)
    overhead_ms: list[float] = field(default_factory=list)
    compute_ms: list[float] = field(default_factory=list)
    observed_ms: list[float] = field(default_factory=list)
    errors: int = 0


def run(args: argparse.Namespace) -> int:
    if shutil.which("redis-server") is None:
        print("plana3r bench service: redis-server is not installed", file=sys.stderr)
        return 2
    logging.getLogger("httpx").setLevel(logging.WARNING)  # the start-up polls, not a line per request
    root = Path(tempfile.mkdtemp(prefix="plana3r-bench-"))
    stack = Stack(root, args.api_processes, shared_socket=args.shared_socket)
    images = [_jpeg(1), _jpeg(2)]
    intr = json.dumps({"fx": 520.0, "fy": 520.0, "cx": 319.5, "cy": 239.5})
    body, post_headers = encode_submission(images, intr, API_KEY)
    try:
        stack.start()
        _warm_up(stack, body, post_headers)
        health = _healthz_ms(stack)
        subs = _submit_phase(stack, body, post_headers, args)
        jobs = _overhead_phase(stack, body, post_headers, args)
    finally:
        stack.stop()
        shutil.rmtree(root, ignore_errors=True)
    res = _results(args, images, health, subs, jobs)
    _report(res, args.json)
    return 0 if res["errors"] == 0 else 1


def _warm_up(stack: Stack, body: bytes, headers: dict[str, str]) -> None:
    with RawClient(stack.api_port) as c:
        for _ in range(20):
            status, _ = c.post("/v1/jobs", body, headers)
            if status != 202:
                raise RuntimeError(f"warm-up submission answered {status}")


def _healthz_ms(stack: Stack, n: int = 300) -> list[float]:
    """The baseline: GET /healthz latencies, the cheapest request this server answers."""
    import httpx

    health = []
    with httpx.Client(base_url=stack.url, timeout=30) as hc:
        for _ in range(n):
            t = time.perf_counter()
            hc.get("/healthz")
            health.append((time.perf_counter() - t) * 1000)
    return health


def _submit_phase(
    stack: Stack, body: bytes, headers: dict[str, str], args: argparse.Namespace
) -> _Submissions:
    """Throughput of the API alone (nothing consumes the queue): `args.concurrency` keep-alive clients,
    spread evenly over the API ports, each sending its share of `args.submissions`."""
    lat: list[float] = []
    errors = 0
    lock = threading.Lock()
    per = [args.submissions // args.concurrency] * args.concurrency
    start = threading.Barrier(args.concurrency + 1, timeout=60)  # a client that cannot connect: fail

    def client_loop(n: int, port: int) -> None:
        nonlocal errors
        with RawClient(port) as cl:
            cl.conn.connect()
            start.wait()
            for _ in range(n):
                t = time.perf_counter()
                status, _ = cl.post("/v1/jobs", body, headers)
                dt = (time.perf_counter() - t) * 1000
                with lock:
                    lat.append(dt)
                    errors += status != 202

    ports = stack.api_ports
    threads = [
        threading.Thread(target=client_loop, args=(n, ports[k % len(ports)])) for k, n in enumerate(per)
    ]
    for th in threads:
        th.start()
    server_pids = [p.pid for p in stack.procs]  # redis-server + uvicorn (and its children)
    profilers = _start_profilers(args.profile, [p.pid for p in stack.procs[1:]]) if args.profile else []
    start.wait()  # every client connected
    cpu0 = _cpu_s(server_pids)
    client0 = time.process_time()
    t0 = time.perf_counter()
    for th in threads:
        th.join()
    wall = time.perf_counter() - t0
    profile = _stop_profilers(profilers) if profilers else None
    n = max(1, len(lat))
    return _Submissions(
        latency_ms=lat,
        errors=errors,
        per_s=len(lat) / wall,
        server_cpu_ms=(_cpu_s(server_pids) - cpu0) * 1000 / n,
        client_cpu_ms=(time.process_time() - client0) * 1000 / n,
        profile=profile,
    )


def _overhead_phase(stack: Stack, body: bytes, headers: dict[str, str], args: argparse.Namespace) -> _Jobs:
    """The workers on, `args.jobs` jobs one at a time: end-to-end = POST sent -> the record's finished_at,
    overhead = end-to-end - compute_ms; and what a client polling the record every 2 ms would see."""
    import redis

    from jobs.store import JobStore

    conn = redis.Redis(port=stack.redis_port, decode_responses=True)
    store = JobStore(conn)
    for key in conn.scan_iter(match="rq:queue:*"):
        conn.delete(key)  # drop the submit phase's backlog
    stack.start_workers(args.workers)
    jobs = _Jobs()
    with RawClient(stack.api_port) as c:
        for _ in range(args.jobs):
            t_send = time.time()
            status, resp = c.post("/v1/jobs", body, headers)
            if status != 202:
                jobs.errors += 1
                continue
            key = store.job_key(json.loads(resp)["id"])
            while conn.hget(key, "status") not in ("succeeded", "failed"):  # cheap: one field, no parsing
                time.sleep(0.002)
            t_seen = time.time()
            h = conn.hgetall(key)
            if h["status"] != "succeeded":
                jobs.errors += 1
                continue
            total = (float(h["finished_at"]) - t_send) * 1000
            jobs.end_to_end_ms.append(total)
            jobs.compute_ms.append(float(h["compute_ms"]))
            jobs.overhead_ms.append(total - float(h["compute_ms"]))
            jobs.observed_ms.append((t_seen - t_send) * 1000)
    return jobs


def _p50_p95(values: list[float]) -> dict[str, float]:
    return {"p50": _pct(values, 50), "p95": _pct(values, 95)}


def _results(
    args: argparse.Namespace, images: list[bytes], health: list[float], subs: _Submissions, jobs: _Jobs
) -> dict:
    """The benchmark's JSON (the `--json` file; the table is printed from it)."""
    server_cpu_ms = subs.server_cpu_ms
    res = {
        "machine": machine_info(),
        "cpu_cores": os.cpu_count(),
        "image_bytes": [len(b) for b in images],
        "healthz_ms": _p50_p95(health),
        "submit_ms": {**_p50_p95(subs.latency_ms), "mean": statistics.fmean(subs.latency_ms)},
        "submissions_per_s": subs.per_s,
        "server_cpu_ms_per_submission": server_cpu_ms,
        "client_cpu_ms_per_submission": subs.client_cpu_ms,
        "projected_submissions_per_s_2_dedicated_cores": 2000.0 / server_cpu_ms if server_cpu_ms else None,
        "load_average_1min": os.getloadavg()[0],
        "concurrency": args.concurrency,
        "api_processes": args.api_processes,
        "api_ports": "one shared" if args.shared_socket else "one per process",
        "submissions": len(subs.latency_ms),
        "end_to_end_ms": _p50_p95(jobs.end_to_end_ms),
        "worker_compute_ms": _p50_p95(jobs.compute_ms),
        "overhead_ms": _p50_p95(jobs.overhead_ms),
        "client_observed_ms": _p50_p95(jobs.observed_ms),
        "jobs": len(jobs.end_to_end_ms),
        "errors": subs.errors + jobs.errors,
        "goals": {"overhead_p50_ms": GOAL_OVERHEAD_P50_MS, "submissions_per_s": GOAL_SUBMISSIONS_PER_S},
    }
    res["goals_met"] = {
        "overhead": res["overhead_ms"]["p50"] <= GOAL_OVERHEAD_P50_MS,
        "throughput": subs.per_s >= GOAL_SUBMISSIONS_PER_S,
    }
    if subs.profile is not None:
        res["profile"] = subs.profile
    return res


def _report(res: dict, json_path: Path | None) -> None:
    print(header_line(res["machine"]))
    _print_table(res)
    if "profile" in res:
        _print_profile(res["profile"])
    if json_path:
        json_path.write_text(json.dumps(res, indent=2))


def _print_table(r: dict) -> None:
    base = r["healthz_ms"]["p50"]
    rows = [
        ("GET /healthz (baseline)", r["healthz_ms"], "", 1.0),
        (
            f"POST /v1/jobs (2x{r['image_bytes'][0] // 1024} KB JPEG, c={r['concurrency']})",
            r["submit_ms"],
            f"{r['submissions_per_s']:.0f}/s",
            r["submit_ms"]["p50"] / base,
        ),
        ("end-to-end (POST -> finished)", r["end_to_end_ms"], "", r["end_to_end_ms"]["p50"] / base),
        ("  worker compute (simulated)", r["worker_compute_ms"], "", r["worker_compute_ms"]["p50"] / base),
        ("  service overhead", r["overhead_ms"], "", r["overhead_ms"]["p50"] / base),
        (
            "client-observed (2 ms polling)",
            r["client_observed_ms"],
            "",
            r["client_observed_ms"]["p50"] / base,
        ),
    ]
    out = [f"{'measure':<46} {'p50 ms':>8} {'p95 ms':>8} {'rate':>8} {'p50/baseline':>13}"]
    for name, d, rate, ratio in rows:
        out.append(f"{name:<46} {d['p50']:8.1f} {d['p95']:8.1f} {rate:>8} {ratio:13.1f}")
    out.append(
        f"CPU per submission: server (API + Redis) {r['server_cpu_ms_per_submission']:.1f} ms, bench client "
        f"{r['client_cpu_ms_per_submission']:.1f} ms; server alone "
        f"on 2 dedicated cores -> {r['projected_submissions_per_s_2_dedicated_cores']:.0f} submissions/s "
        f"(projection); load average during the run: {r['load_average_1min']:.1f}"
    )
    g = r["goals_met"]
    out.append(
        f"goals: overhead p50 <= {GOAL_OVERHEAD_P50_MS:.0f} ms: {'met' if g['overhead'] else 'NOT met'}; "
        f">= {GOAL_SUBMISSIONS_PER_S:.0f} submissions/s: {'met' if g['throughput'] else 'NOT met'} "
        f"({r['cpu_cores']} cores, {r['submissions']} submissions, {r['jobs']} jobs, {r['errors']} errors)"
    )
    print("\n".join(out))


# ------------------------------------------------------------------------------------------- --profile
# Where the API's CPU goes per submission, by frame: py-spy samples every API process (and, with
# --shared-socket, uvicorn's worker children) while the submit phase runs; samples of idle threads are not
# recorded, so the shares are shares of the processes' busy time.
_PROFILE_RATE = 200  # samples per second per process


def _start_profilers(folder: Path, pids: list[int]) -> list[tuple[subprocess.Popen, Path]]:
    py_spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(py_spy).exists():
        raise SystemExit("plana3r bench service --profile needs py-spy (pip install py-spy)")
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for pid in pids:
        path = folder / f"api_{pid}.txt"
        argv = [py_spy, "record", "--pid", str(pid), "--format", "raw", "--rate", str(_PROFILE_RATE),
                "--subprocesses", "--nonblocking", "--output", str(path)]  # fmt: skip
        out.append((subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), path))
    time.sleep(1.0)  # py-spy attaches
    return out


def _stop_profilers(profilers: list[tuple[subprocess.Popen, Path]]) -> dict:
    import signal

    for proc, _ in profilers:
        proc.send_signal(signal.SIGINT)  # py-spy writes its output on SIGINT
    for proc, _ in profilers:
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return summarise_stacks([path for _, path in profilers if path.exists()])


def summarise_stacks(paths: list[Path], top: int = 25) -> dict:
    """Collapsed stacks ("frame;frame;...;leaf count" lines) -> the frames' inclusive and self shares."""
    inclusive: dict[str, int] = {}
    leaf: dict[str, int] = {}
    total = 0
    for path in paths:
        for line in path.read_text().splitlines():
            stack, _, count = line.rpartition(" ")
            if not stack or not count.isdigit():
                continue
            n = int(count)
            total += n
            frames = [f.strip() for f in stack.split(";") if f.strip()]
            for f in set(frames):
                inclusive[f] = inclusive.get(f, 0) + n
            if frames:
                leaf[frames[-1]] = leaf.get(frames[-1], 0) + n

    def ranked(d: dict[str, int]) -> list[dict]:
        rows = sorted(d.items(), key=lambda kv: -kv[1])[:top]
        return [{"frame": f, "share": n / total} for f, n in rows]

    return {"samples": total, "inclusive": ranked(inclusive), "self": ranked(leaf)}


def _print_profile(p: dict) -> None:
    print(f"\nAPI processes, py-spy, {p['samples']} busy samples during the submit phase")
    for kind in ("inclusive", "self"):
        print(f"{kind}:")
        for row in p[kind]:
            print(f"  {row['share']:6.1%}  {row['frame']}")
