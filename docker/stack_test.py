"""`make docker-test`: the Docker stack built and run for real on this host, end to end.

In one command (docs/deployment.md, "The stack, tested"):
  1. start dockerd (`--bridge=none --iptables=false`) if none answers, and stop only that one at the end;
  2. build the local bases from Debian's packages (docker/local-bases.sh), the API image and the CPU worker
     image (docker/Dockerfile.worker, target worker-cpu; torch's CPU wheel from this host's pip configuration
     into docker/wheels/);
  3. check the images: no torch in the API image, no compiler in either runtime image, their sizes;
  4. `up -d` the compose stack with the host-network and CPU overrides (every service on 127.0.0.1), wait
     for every health check, check that no container runs as root;
  5. submit a real fixture pair (tests/data/real) with an API key, poll, download result.json and scene.glb:
     the GLB passes the Khronos validator, the poses match `plana3r reconstruct` of the same pair on the host
     to 1e-4;
  6. submit it again, kill the worker's process (SIGKILL from the host, as the kernel's OOM killer would)
     while the job runs, and see the job finish after Docker restarts the worker (attempts = 2), intact;
  7. restart Redis (AOF only, no RDB snapshot) and see the finished jobs still listed and served;
  8. take the stack down, and check that no container, network or dangling image of its own is left.
Needs root (debootstrap, dockerd), debootstrap, docker.io, docker-compose (or Compose v2), node (the
validator, tools/) and the project's venv (`make install`). Exit 0 when every step passed.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
PAIR = REPO / "tests" / "data" / "real" / "demon_tum_rgbd" / "pair_00001"
IMAGES = [PAIR / "rgb" / "0000.jpg", PAIR / "rgb" / "0001.jpg"]
PROJECT = "plana3r-docker-test"
COMPOSE_FILES = ("docker-compose.yml", "docker-compose.host.yml", "docker-compose.cpu.yml")
LOCAL_BASES = {
    "PLANA3R_PYTHON_IMAGE": "plana3r-local/python:3.11",
    "PLANA3R_REDIS_IMAGE": "plana3r-local/redis:7",
}
TORCH = "torch==2.13.0+cpu"  # pyproject's pin, torch's CPU build
POSE_TOL = 1e-4
PLANA3R = Path(sys.executable).with_name("plana3r")  # the host's install (make install)
T0 = time.monotonic()


class StackTestError(RuntimeError):
    pass


def log(msg: str) -> None:
    print(f"[docker-test {time.monotonic() - T0:5.0f} s] {msg}", flush=True)  # noqa: T201 (CLI output)


def run(*cmd: str, env: dict | None = None, capture: bool = False, check: bool = True) -> str:
    out = subprocess.run(
        cmd, cwd=REPO, env=env, check=False, text=True, stdout=subprocess.PIPE if capture else None
    )
    if check and out.returncode != 0:
        raise StackTestError(f"`{' '.join(cmd)}` exited {out.returncode}")
    return (out.stdout or "").strip()


def expect(ok: bool, what: str) -> None:
    if not ok:
        raise StackTestError(what)
    log(f"ok: {what}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def engine_answers() -> bool:
    return subprocess.run(["docker", "info"], capture_output=True, check=False).returncode == 0


def start_dockerd(work: Path) -> subprocess.Popen | None:
    """None if an engine already answers; else the dockerd this run started (stopped at the end)."""
    if engine_answers():
        log("a Docker engine is running: using it")
        return None
    log("no Docker engine answers: starting dockerd --bridge=none --iptables=false")
    proc = subprocess.Popen(
        ["dockerd", "--bridge=none", "--iptables=false"],
        stdout=(work / "dockerd.log").open("w"),
        stderr=subprocess.STDOUT,
    )
    for _ in range(120):
        if engine_answers():
            return proc
        if proc.poll() is not None:
            raise StackTestError(
                f"dockerd exited {proc.returncode}: {(work / 'dockerd.log').read_text()[-2000:]}"
            )
        time.sleep(0.5)
    raise StackTestError("dockerd did not answer within 60 s")


def stop_dockerd(proc: subprocess.Popen) -> None:
    log("stopping the dockerd this run started")
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def compose_cmd() -> list[str]:
    """Compose v2 (`docker compose`) where installed, else Debian's docker-compose (1.29)."""
    if subprocess.run(["docker", "compose", "version"], capture_output=True, check=False).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise StackTestError(
        "neither `docker compose` nor docker-compose is installed (apt-get install docker-compose)"
    )


class Stack:
    def __init__(self, work: Path):
        self.work = work
        self.key = secrets.token_hex(24)
        self.port, self.redis_port = free_port(), free_port()
        self.env = {
            **os.environ,
            **LOCAL_BASES,
            "PLANA3R_API_KEYS": self.key,
            "PLANA3R_REDIS_PASSWORD": secrets.token_hex(24),
            "PLANA3R_PORT": str(self.port),
            "PLANA3R_REDIS_PORT": str(self.redis_port),
            "PLANA3R_TORCH_INDEX": "",  # torch's CPU wheel is in docker/wheels/; no index to try
            "PLANA3R_CHECKPOINT_DIR": str(work / "checkpoints"),
        }
        self.base = [*compose_cmd(), "-p", PROJECT, *(a for f in COMPOSE_FILES for a in ("-f", f))]
        self.url = f"http://127.0.0.1:{self.port}"
        self.http = httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {self.key}"}, timeout=30
        )

    def compose(self, *args: str, capture: bool = False) -> str:
        return run(*self.base, *args, env=self.env, capture=capture)

    def containers(self, service: str | None = None) -> list[str]:
        flt = ["--filter", f"label=com.docker.compose.project={PROJECT}"]
        if service:
            flt += ["--filter", f"label=com.docker.compose.service={service}"]
        return run("docker", "ps", "-aq", *flt, capture=True).split()

    def inspect(self, cid: str, fmt: str) -> str:
        return run("docker", "inspect", "-f", fmt, cid, capture=True)

    def wait_healthy(self, timeout: float = 900) -> None:
        deadline = time.monotonic() + timeout
        while True:
            ids = self.containers()
            states = {
                self.inspect(c, '{{index .Config.Labels "com.docker.compose.service"}}'): self.inspect(
                    c,
                    "{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}}",
                )
                for c in ids
            }
            if len(ids) == 3 and all(s == "running healthy" for s in states.values()):
                log(f"every container is healthy: {sorted(states)}")
                return
            if time.monotonic() > deadline:
                raise StackTestError(f"health checks did not pass within {timeout:.0f} s: {states}")
            time.sleep(3)

    # --- the API, as a client with a key would use it
    def get(self, path: str, tries: int = 120) -> httpx.Response:
        """GET, waiting out 503s and refused connections (Redis or the API restarting)."""
        for _ in range(tries):
            try:
                r = self.http.get(path)
                if r.status_code != 503:
                    return r
            except httpx.TransportError:
                pass
            time.sleep(1)
        raise StackTestError(f"GET {path}: no answer but 503 / connection errors for {tries} s")

    def submit(self, options: dict | None = None) -> str:
        files = [("images", (p.name, p.read_bytes(), "image/jpeg")) for p in IMAGES]
        k = np.loadtxt(PAIR / "intrinsics.txt")
        data = {"intrinsics": json.dumps({"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]})}
        if options:
            data["options"] = json.dumps(options)
        r = self.http.post("/v1/jobs", files=files, data=data)
        expect(r.status_code == 202, f"POST /v1/jobs with the key: {r.status_code} {r.text[:300]}")
        return r.json()["id"]

    def wait_job(self, job_id: str, until: tuple[str, ...], timeout: float = 1200, poll_s: float = 2) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = self.get(f"/v1/jobs/{job_id}").json()
            if job["status"] in until:
                return job
            if job["status"] in ("failed", "canceled"):
                raise StackTestError(f"job {job_id} {job['status']}: {job.get('error')}")
            if job["status"] == "succeeded":
                raise StackTestError(f"job {job_id} succeeded, not {until}")
            time.sleep(poll_s)
        raise StackTestError(f"job {job_id} not {until} within {timeout:.0f} s")

    def download(self, job: dict, out: Path) -> tuple[Path, Path]:
        out.mkdir(parents=True)
        paths = []
        for link, name in ((job["links"]["result"], "result.json"), (job["links"]["scene_glb"], "scene.glb")):
            r = self.get(link)
            expect(
                r.status_code == 200 and len(r.content) > 0,
                f"GET {link}: {r.status_code}, {len(r.content)} bytes",
            )
            (out / name).write_bytes(r.content)
            paths.append(out / name)
        return paths[0], paths[1]


def poses(result: Path) -> np.ndarray:
    return np.array([v["T_1_from_k"] for v in json.loads(result.read_text())["views"]], dtype=float)


def check_job_output(result: Path, glb: Path, host_result: Path, what: str) -> None:
    report = json.loads(run("node", "tools/validate_gltf.mjs", str(glb), capture=True))[0]
    issues = report["issues"]
    expect(issues["numErrors"] == 0, f"{what}: scene.glb passes the Khronos glTF validator ({issues})")
    diff = float(np.abs(poses(result) - poses(host_result)).max())
    expect(
        diff <= POSE_TOL,
        f"{what}: poses T_1_from_k match the host's `plana3r reconstruct` (max |diff| {diff:.2e})",
    )


def check_images() -> dict[str, int]:
    """No torch in the API image; no compiler in the runtime images; their sizes (bytes)."""
    probe = ["docker", "run", "--rm", "--network", "none", "--entrypoint", "python"]
    out = subprocess.run(
        [*probe, "plana3r-api:latest", "-c", "import torch"], capture_output=True, text=True, check=False
    )
    expect(out.returncode != 0 and "No module named 'torch'" in out.stderr, "the API image has no torch")
    code = "import sys, service.app, jobs.store; print(sorted(m for m in sys.modules if 'torch' in m))"
    expect(
        run(*probe, "plana3r-api:latest", "-c", code, capture=True) == "[]",
        "importing the API imports no torch",
    )
    tools = (
        "import shutil; print([t for t in ('gcc', 'g++', 'cc', 'c++', 'make', 'nvcc') if shutil.which(t)])"
    )
    for image in ("plana3r-api:latest", "plana3r-worker-cpu:latest"):
        expect(run(*probe, image, "-c", tools, capture=True) == "[]", f"{image}: no build tools")
    sizes = {}
    for image in (
        "plana3r-api:latest",
        "plana3r-worker-cpu:latest",
        *LOCAL_BASES.values(),
        "plana3r-local/debian:12",
    ):
        sizes[image] = int(run("docker", "image", "inspect", "-f", "{{.Size}}", image, capture=True))
    for image, size in sizes.items():
        log(f"image size {image}: {size / 1e6:.0f} MB")
    log(
        "worker-cpu layers:\n"
        + run(
            "docker",
            "history",
            "--format",
            "{{.Size}}\t{{.CreatedBy}}",
            "plana3r-worker-cpu:latest",
            capture=True,
        )
    )
    return sizes


def build(stack: Stack) -> None:
    log("local bases from Debian's packages: docker/local-bases.sh")
    run("bash", "docker/local-bases.sh")
    log(f"torch's CPU wheel from this host's pip configuration into docker/wheels/: {TORCH}")
    run(sys.executable, "-m", "pip", "download", "-q", "--no-deps", "-d", "docker/wheels", TORCH)
    # the CPU builder stage keeps a tag: it is the layer cache of the next build, not a dangling image
    log("worker-cpu's builder stage (tagged plana3r-worker-cpu:builder)")
    run(
        "docker",
        "build",
        "--network",
        "host",
        "-f",
        "docker/Dockerfile.worker",
        "--target",
        "cpu-builder",
        "-t",
        "plana3r-worker-cpu:builder",
        "--build-arg",
        f"PYTHON_IMAGE={LOCAL_BASES['PLANA3R_PYTHON_IMAGE']}",
        "--build-arg",
        "TORCH_INDEX=",
        ".",
    )
    log("the API and CPU worker images: compose build")
    stack.compose("build", "api-host", "worker-cpu")


def fault_worker_killed(stack: Stack, host_result: Path) -> str:
    """Kill the worker's process while a job runs; the job must finish on its second attempt. A job can be
    quick here (seconds on an idle machine): one that finished before the kill landed is tried again."""
    every_output = [
        "glb",
        "glb_textured",
        "ply",
        "views",
        "json",
        "colmap",
        "nerfstudio",
        "pointcloud",
        "usdz",
    ]
    for _ in range(3):
        job_id = stack.submit({"outputs": every_output})  # the longest job this pair makes
        job = stack.wait_job(job_id, ("running", "succeeded"), poll_s=0.1)
        if job["status"] != "running":
            log(f"job {job_id} finished before it was seen running; another one")
            continue
        (cid,) = stack.containers("worker-cpu")
        restarts = int(stack.inspect(cid, "{{.RestartCount}}"))
        os.kill(int(stack.inspect(cid, "{{.State.Pid}}")), signal.SIGKILL)
        log(f"killed the worker's process (its container's init, SIGKILL from the host) mid-job {job_id}")
        deadline = time.monotonic() + 120
        while int(stack.inspect(cid, "{{.RestartCount}}")) == restarts:
            if time.monotonic() > deadline:
                raise StackTestError("Docker did not restart the killed worker within 120 s")
            time.sleep(1)
        log("Docker restarted the worker container (restart: unless-stopped)")
        job = stack.wait_job(job_id, ("succeeded",))
        if job["attempts"] == 1:
            log(f"job {job_id} had finished before the kill landed; another one")
            continue
        expect(job["attempts"] == 2, f"the job finished on its second attempt (attempts = {job['attempts']})")
        result, glb = stack.download(job, stack.work / "job2")
        check_job_output(result, glb, host_result, "job run through a worker kill")
        return job_id
    raise StackTestError("three jobs finished before the worker could be killed in the middle of one")


def fault_redis_restart(stack: Stack, job_ids: list[str]) -> None:
    before = stack.get(f"/v1/jobs/{job_ids[0]}/result").content
    stack.compose("restart", "redis")
    log("restarted the Redis container")
    stack.wait_healthy(timeout=300)
    listed = {j["id"]: j["status"] for j in stack.get("/v1/jobs?limit=100").json()["data"]}
    expect(
        all(listed.get(j) == "succeeded" for j in job_ids), f"finished jobs still listed after it: {listed}"
    )
    expect(stack.get(f"/v1/jobs/{job_ids[0]}/result").content == before, "and their result.json is unchanged")


def leftovers(networks_before: set[str]) -> None:
    flt = ["--filter", f"label=com.docker.compose.project={PROJECT}"]
    expect(run("docker", "ps", "-aq", *flt, capture=True) == "", "no container of the stack is left")
    nets = set(run("docker", "network", "ls", "-q", capture=True).split())
    expect(
        run("docker", "network", "ls", "-q", *flt, capture=True) == "" and nets <= networks_before,
        "no network of the stack is left (none was created: host networking)",
    )
    run("docker", "image", "prune", "-f", "--filter", "label=io.plana3r.image", capture=True)
    dangling = run(
        "docker", "images", "-q", "-f", "dangling=true", "-f", "label=io.plana3r.image", capture=True
    )
    expect(dangling == "", "no dangling image of its own (replaced builds pruned)")


def main() -> int:
    work = Path(tempfile.mkdtemp(prefix="plana3r-docker-test-"))
    dockerd = None
    stack = None
    networks_before: set[str] = set()
    up = False
    ok = False
    try:
        dockerd = start_dockerd(work)
        networks_before = set(run("docker", "network", "ls", "-q", capture=True).split())
        stack = Stack(work)
        # the host's reconstruction of the same pair, meanwhile (it is the reference for the poses)
        host_out = work / "host"
        k_file = PAIR / "intrinsics.txt"
        host = subprocess.Popen(
            [
                str(Path(sys.executable).with_name("plana3r")),
                "reconstruct",
                "--intrinsics",
                str(k_file),
                "--outputs",
                "json",
                "--out",
                str(host_out),
                *map(str, IMAGES),
            ],
            stdout=(work / "host.log").open("w"),
            stderr=subprocess.STDOUT,
            cwd=REPO,
        )
        build(stack)
        check_images()
        log(f"compose up: API on 127.0.0.1:{stack.port}, Redis on 127.0.0.1:{stack.redis_port}")
        up = True
        stack.compose("up", "-d")
        nets = set(run("docker", "network", "ls", "-q", capture=True).split())
        expect(nets == networks_before, "compose up created no network (no bridge: host networking only)")
        stack.wait_healthy()
        for cid in stack.containers():
            service = stack.inspect(cid, '{{index .Config.Labels "com.docker.compose.service"}}')
            uid = run("docker", "exec", cid, "id", "-u", capture=True)
            mode = stack.inspect(cid, "{{.HostConfig.NetworkMode}}")
            expect(uid != "0" and mode == "host", f"{service}: runs as uid {uid}, network mode {mode}")
        ready = stack.get("/readyz").json()
        expect(ready.get("ready") is True, f"/readyz: {ready}")
        unauth = httpx.get(f"{stack.url}/v1/jobs", timeout=10)
        expect(unauth.status_code == 401, f"/v1/jobs without the key: {unauth.status_code}")

        expect(host.wait() == 0, "host `plana3r reconstruct` of the pair finished")
        host_result = host_out / "result.json"
        # job 1 as an operator would submit it (the README's command): the project's client
        out = subprocess.run(
            [
                str(PLANA3R),
                "submit",
                "--server",
                stack.url,
                "--api-key",
                stack.key,
                "--intrinsics",
                str(PAIR / "intrinsics.txt"),
                "--out",
                str(work / "job1"),
                "--no-progress",
                *map(str, IMAGES),
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=False,
        )
        found = re.search(r"job (\S+) succeeded", out.stderr)
        expect(out.returncode == 0 and found is not None, f"plana3r submit: {out.stderr.strip()[-300:]}")
        job1 = found.group(1)
        check_job_output(work / "job1" / "result.json", work / "job1" / "scene.glb", host_result, "job 1")
        job2 = fault_worker_killed(stack, host_result)
        fault_redis_restart(stack, [job1, job2])
        ok = True
    except StackTestError as e:
        log(f"FAILED: {e}")
    finally:
        if stack is not None and up:
            if not ok:
                subprocess.run([*stack.base, "logs", "--tail", "60"], cwd=REPO, env=stack.env, check=False)
            stack.compose("down", "--volumes", "--remove-orphans")
            try:
                leftovers(networks_before)
            except StackTestError as e:
                log(f"FAILED: {e}")
                ok = False
        if dockerd is not None:
            stop_dockerd(dockerd)
        shutil.rmtree(work, ignore_errors=True)
    log(f"{'passed' if ok else 'FAILED'}; wall time {time.monotonic() - T0:.0f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
