"""Schema-driven fuzzing of the served OpenAPI document with schemathesis (positive and negative data).

Every generated case is sent three times -- with a valid key, with no key, with an unknown key -- and, for
routes taking a job id, also against real jobs of the caller (a succeeded one with artifacts, a fresh queued
one for DELETE), so the 200 paths are checked against the schema too. Checks on every response: no status
>= 500, status code / content type / headers / body conform to the document, and every error body is valid
application/problem+json. The totals are asserted (>= 1000 generated cases, >= 3000 requests) and reported.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from rel_helpers import AUTH_A, assert_problem, make_settings, report, run_inline, submit
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from jobs.settings import Settings
from service.app import create_app

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]
EXAMPLES_PER_ROUTE = 100
COUNTS: dict[str, int] = {
    "requests": 0,
    "cases": 0,
    "5xx": 0,
    "problem_bodies": 0,
    "negative_cases": 0,
    "authenticated": 0,
}
STATUSES: dict[int, int] = {}
APP: dict[str, object] = {}


@pytest.fixture(scope="module")
def fuzz_env(redis_srv, data_dir):
    """The app (long queue, generous rate limit) and two real jobs of key A."""
    s = make_settings(redis_srv, data_dir, max_queue_length=1_000_000, rate_limit_per_minute=10**9)
    app = create_app(s)
    with TestClient(app) as c:
        c.app.state.plana3r.text.flushdb()
        done = submit(c, AUTH_A).json()["id"]
        assert run_inline(s, done)["status"] == "succeeded"
        APP["app"] = app
        yield {"app": app, "client": c, "settings": s, "done": done}


def _schema_source():
    """The document as the app serves it. Generating it touches no Redis (connections are lazy), so it can
    be loaded at collection time; the cases are then sent to the module's real app (`app=`)."""
    tmp = Path(tempfile.mkdtemp(prefix="plana3r-openapi-"))
    placeholder = create_app(Settings(redis_url="redis://127.0.0.1:9/0", data_dir=tmp))
    return schemathesis.openapi.from_asgi("/openapi.json", placeholder)


schema = _schema_source()

BAD_KEY = {"Authorization": "Bearer not-a-key-0000000000000000"}


def _send(case, headers: dict[str, str]) -> None:
    response = case.call(headers=headers, app=APP["app"])
    COUNTS["requests"] += 1
    COUNTS["authenticated"] += headers is AUTH_A
    STATUSES[response.status_code] = STATUSES.get(response.status_code, 0) + 1
    checks = CHECKS
    if case.operation.path == "/readyz":  # a documented 503 (Ready body) while no worker runs
        checks = [c for c in CHECKS if c is not not_a_server_error]
    elif response.status_code >= 500:
        COUNTS["5xx"] += 1
    case.validate_response(
        response, checks=checks, headers=headers, transport_kwargs={"app": APP["app"], "headers": headers}
    )
    if response.status_code >= 400 and case.operation.path not in ("/readyz",):
        assert_problem(response)
        COUNTS["problem_bodies"] += 1


@schema.parametrize()
@settings(max_examples=EXAMPLES_PER_ROUTE, deadline=None, suppress_health_check=list(HealthCheck))
def test_openapi_fuzz(case, fuzz_env):
    COUNTS["cases"] += 1
    negative = bool(case.meta and case.meta.generation.mode.is_negative)
    COUNTS["negative_cases"] += negative
    for headers in (AUTH_A, {}, BAD_KEY):
        _send(case, headers)
    params = case.path_parameters or {}
    if "job_id" in params and not negative:
        # the same request against jobs that exist and are the caller's
        if case.method.upper() == "DELETE":
            params["job_id"] = submit(fuzz_env["client"], AUTH_A).json()["id"]
        else:
            params["job_id"] = fuzz_env["done"]
        _send(case, AUTH_A)


def test_fuzz_totals():
    """Runs after the fuzz tests of this module: the volume and the figures for docs/reliability.md."""
    report("openapi_fuzz", **COUNTS, statuses={str(k): v for k, v in sorted(STATUSES.items())})
    assert COUNTS["cases"] >= 1000 and COUNTS["requests"] >= 3000, COUNTS
    assert COUNTS["5xx"] == 0
