"""Fixtures of the reliability suite: the service tests' private Redis, settings and in-process API
(re-exported from tests/service/conftest.py, not duplicated)."""

from __future__ import annotations

from rel_helpers import svc_conftest

redis_srv = svc_conftest.redis_srv
data_dir = svc_conftest.data_dir
rconn = svc_conftest.rconn
settings = svc_conftest.settings
client = svc_conftest.client
