"""The worker's network precision: one setting (PLANA3R_PRECISION / `plana3r worker --precision`), checked
when the settings are read, applied when the model is loaded, and reported in the heartbeat."""

from __future__ import annotations

import argparse

import pytest
from pydantic import ValidationError

from jobs.settings import Settings


def test_precision_setting_is_validated_from_the_environment(monkeypatch):
    assert Settings().precision == "fp32"
    monkeypatch.setenv("PLANA3R_PRECISION", "int8")
    assert Settings().precision == "int8"
    monkeypatch.setenv("PLANA3R_PRECISION", "fp16")
    with pytest.raises(ValidationError, match="precision must be one of fp32, bf16, int8"):
        Settings()


def test_worker_flag_overrides_the_variable(monkeypatch):
    from jobs.settings import get_settings
    from worker.command import _settings_from, configure

    monkeypatch.setenv("PLANA3R_PRECISION", "bf16")
    p = argparse.ArgumentParser()
    configure(p)
    args = p.parse_args(["--precision", "int8"])
    try:
        assert _settings_from(args, get_settings).precision == "int8"
    finally:
        get_settings.cache_clear()
    with pytest.raises(SystemExit):
        p.parse_args(["--precision", "int4"])


def test_real_backend_loads_the_model_at_the_precision_and_says_so(tmp_path):
    import redis

    from worker.backends import load_backend
    from worker.command import _runtime

    backend = load_backend("real")
    info = backend.start("tiny", None, "cpu", "int8")
    assert info["precision"] == "int8" and backend.model.precision == "int8"
    conn = redis.Redis(port=1)  # never connected
    rt = _runtime(argparse.Namespace(name="w-test"), Settings(data_dir=tmp_path), backend, info, conn, conn)
    assert rt.info["precision"] == "int8"
