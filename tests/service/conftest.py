"""Fixtures: a private redis-server per test module (free port, AOF on), settings and an in-process API."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import redis
from fastapi.testclient import TestClient
from svc_helpers import RedisServer

from jobs.settings import Settings
from service.app import create_app

KEY_A = "key-a-0123456789abcdef"
KEY_B = "key-b-fedcba9876543210"
AUTH_A = {"Authorization": f"Bearer {KEY_A}"}
AUTH_B = {"Authorization": f"Bearer {KEY_B}"}


@pytest.fixture(scope="module")
def redis_srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    srv = RedisServer(tmp_path_factory.mktemp("redis"))
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("store")


@pytest.fixture()
def rconn(redis_srv: RedisServer) -> Iterator[redis.Redis]:
    conn = redis.Redis.from_url(redis_srv.url, decode_responses=True)
    yield conn
    conn.close()


def make_settings(redis_srv: RedisServer, data_dir: Path, **kw) -> Settings:
    base = dict(
        redis_url=redis_srv.url,
        data_dir=data_dir,
        api_keys=f"{KEY_A},{KEY_B}",
        pipeline="worker.backends:SimulatedBackend",
        worker_heartbeat_s=0.5,
        worker_ttl_s=2.0,
        reaper_interval_s=0.5,
        rate_limit_per_minute=10_000,
    )
    base.update(kw)
    return Settings(**base)


@pytest.fixture()
def settings(redis_srv: RedisServer, data_dir: Path) -> Settings:
    return make_settings(redis_srv, data_dir)


@pytest.fixture()
def client(settings: Settings, rconn: redis.Redis) -> Iterator[TestClient]:
    rconn.flushdb()
    with TestClient(create_app(settings)) as c:
        yield c
