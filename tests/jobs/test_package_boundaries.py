"""The package layout's rules, checked: the worker never imports FastAPI, `service` and `worker` never import
each other, `jobs` imports neither (nor FastAPI), and the API process imports no torch."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _imports(package: str) -> dict[str, set[str]]:
    """{module file: top-level package names it imports} for every .py file of `package`."""
    out: dict[str, set[str]] = {}
    for path in sorted((REPO / package).rglob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
            elif (
                isinstance(node, ast.Call)
                and getattr(node.func, "attr", "") == "import_module"
                and node.args
                and isinstance(node.args[0], ast.Constant)
            ):
                names.add(str(node.args[0].value).split(".")[0])
        out[str(path.relative_to(REPO))] = names
    return out


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("service", {"worker"}),
        ("worker", {"service", "fastapi", "starlette"}),
        ("jobs", {"service", "worker", "fastapi", "starlette"}),
    ],
)
def test_static_imports_respect_the_layout(package, forbidden):
    bad = {f: sorted(names & forbidden) for f, names in _imports(package).items() if names & forbidden}
    assert not bad, f"{package} imports {bad}"


def _loaded_after(code: str) -> list[str]:
    probe = code + "\nimport json, sys; print(json.dumps(sorted(m.split('.')[0] for m in sys.modules)))"
    p = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_worker_process_imports_no_fastapi():
    mods = _loaded_after(
        "import worker.command, worker.tasks, worker.runtime, worker.backends, worker.reaper\n"
        "from worker.backends import load_backend\n"
        "b = load_backend('simulated'); b.start('tiny', None, 'cpu')"
    )
    assert "fastapi" not in mods and "starlette" not in mods and "service" not in mods


def test_api_process_imports_no_torch_and_no_worker():
    mods = _loaded_after(
        "from service.app import create_app\nimport service.routes_jobs, service.serve\n"
        "from jobs.manifest import predicts_fov\nfrom plana3r_core.inputs.preprocess import plan_geometry\n"
        "assert predicts_fov('plana3r-v2') and not predicts_fov('tiny')"
    )
    assert "torch" not in mods and "worker" not in mods


def test_job_store_owns_its_connection():
    """Nothing outside jobs/store.py reaches into the store's Redis connection (`store.r.*`)."""
    import redis

    from jobs.store import JobStore

    conn = redis.Redis(port=1)  # never connected: building a store only registers its scripts
    store = JobStore(conn)
    public = {name for name, value in vars(store).items() if value is conn and not name.startswith("_")}
    assert not public and not hasattr(store, "r")  # the connection is an instance attribute, kept private
    assert any(value is conn for value in vars(store).values())  # (and it is there: the check can see it)
    offenders = []
    for package in ("service", "worker", "jobs"):
        for path in (REPO / package).rglob("*.py"):
            text = path.read_text()
            if "store.r." in text or "store._r" in text:
                offenders.append(str(path.relative_to(REPO)))
    assert not offenders


def test_heartbeat_says_what_was_loaded(tmp_path):
    """A simulated worker is ready but loaded no extension, and says so (it used to claim ext_loaded)."""
    import argparse

    import redis

    from jobs.settings import Settings
    from worker.backends import load_backend
    from worker.command import _runtime

    backend = load_backend("simulated")
    info = backend.start("tiny", None, "cpu")
    args = argparse.Namespace(name="w-test")
    conn = redis.Redis(port=1)  # never connected: registering scripts does no I/O
    rt = _runtime(args, Settings(data_dir=tmp_path), backend, info, conn, conn)
    assert rt.info["ready"] is True and rt.info["ext_loaded"] is False and rt.info["backend"] == "simulated"
