"""Shared state of one app instance and the dependencies routes take (auth, stores)."""

from __future__ import annotations

import hmac
import time
from dataclasses import dataclass
from typing import Annotated

import redis
from anyio import CapacityLimiter
from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from jobs.results import ResultStore
from jobs.settings import Settings, hash_key
from jobs.store import JobStore
from service.metrics import RequestMetrics
from service.problems import ProblemError

ANONYMOUS = "anonymous"  # owner of every job when auth is off (loopback only)


@dataclass
class AppState:
    settings: Settings
    text: redis.Redis  # decoded strings: our records
    raw: redis.Redis  # bytes: RQ
    store: JobStore
    results: ResultStore
    metrics: RequestMetrics
    key_hashes: frozenset[str]
    submit_limiter: CapacityLimiter  # Settings.submit_threads: submissions handled at once


def get_state(request: Request) -> AppState:
    return request.app.state.plana3r


async def state_dep(request: Request) -> AppState:
    """`get_state` as a dependency. Dependencies that do no I/O are `async def`: FastAPI runs a plain `def`
    dependency in the thread pool, a thread hand-off per request for a dict lookup."""
    return get_state(request)


StateDep = Annotated[AppState, Depends(state_dep)]

_bearer = HTTPBearer(auto_error=False, description="an API key from PLANA3R_API_KEYS")


async def get_owner(
    state: StateDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> str:
    """The caller's identity: the hash of its API key (keys are never stored or logged in clear).

    `async def` on purpose: one SHA-256 of a short key and constant-time compares, no I/O, so it runs on the
    event loop instead of taking a thread-pool hop per request."""
    if not state.settings.auth_enabled:
        return ANONYMOUS
    if credentials is None or credentials.scheme.lower() != "bearer" or not credentials.credentials:
        raise ProblemError(
            "unauthorized", "send 'Authorization: Bearer <API key>'", headers={"WWW-Authenticate": "Bearer"}
        )
    digest = hash_key(credentials.credentials.strip())
    found = False
    for known in state.key_hashes:  # compare against every key, in constant time each
        found |= hmac.compare_digest(digest, known)
    if not found:
        raise ProblemError("unauthorized", "unknown API key", headers={"WWW-Authenticate": "Bearer"})
    return digest


OwnerDep = Annotated[str, Depends(get_owner)]


def check_rate(state: AppState, owner: str) -> None:
    """Fixed one-minute window per key, counted in Redis (shared by every API replica)."""
    limit = state.settings.rate_limit_per_minute
    now = time.time()
    if state.store.count_submission(owner, int(now // 60)) > limit:
        retry = max(1, int(60 - now % 60) + 1)
        raise ProblemError(
            "rate-limited",
            f"more than {limit} submissions per minute with this key",
            headers={"Retry-After": str(retry)},
        )
