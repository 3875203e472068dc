"""Process settings of the API, the worker and `plana3r serve`, read from `PLANA3R_*` environment variables.

Settings are built by `get_settings()` (cached), never at import, so tests and `plana3r serve` can set the
environment first. API keys are turned into SHA-256 hashes as soon as they are read; the plain keys are
not kept on the settings object.
"""

from __future__ import annotations

import hashlib
import ipaddress
from functools import lru_cache
from pathlib import Path
from typing import Annotated

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


def hash_key(key: str) -> str:
    """The stored form of an API key (hex SHA-256). Keys are long random strings, so no salt/KDF is needed."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Everything configurable about the service. Env var = `PLANA3R_` + field name in upper case."""

    model_config = SettingsConfigDict(env_prefix="PLANA3R_", env_ignore_empty=True, extra="ignore")

    # --- where things are
    redis_url: str = Field("redis://127.0.0.1:6379/0", description="Redis holding queues and job records")
    data_dir: Path = Field(Path("data"), description="result store root (inputs and artifacts per job)")
    queue_prefix: str = Field("plana3r", description="prefix of every Redis key and queue name")

    # --- auth
    api_keys: Annotated[list[SecretStr], NoDecode] = Field(
        default_factory=list, description="comma-separated API keys; empty = auth off (loopback only)"
    )
    auth_disabled: bool = Field(False, description="explicitly switch auth off (allowed only on loopback)")
    bind_host: str = Field("127.0.0.1", description="the host the API is bound to (set by `plana3r serve`)")

    # --- models
    models: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["tiny"], description="model names the API accepts (each needs a worker)"
    )
    model: str = Field("tiny", description="model a worker loads")
    checkpoint: Path | None = Field(None, description="checkpoint file for a non-embedded model (worker)")
    device: str = Field("auto", description="worker device: auto, cpu, cuda, cuda:N")
    precision: str = Field(
        "fp32",
        description="worker network precision: fp32, bf16 or int8 (docs/benchmarks.md, Model precision)",
    )
    pipeline: str = Field(
        "real",
        description="worker backend: 'real' (the model), 'simulated' (no model) or 'module:Class'",
    )

    fsync_uploads: bool = Field(
        False,
        description="fsync uploaded files before answering 202 (Redis AOF everysec has the same window)",
    )

    # --- limits
    max_images: int = Field(16, ge=1, le=64, description="images per job")
    min_images: int = Field(1, ge=1, description="images per job (at least; one image runs as a pair)")
    max_image_bytes: int = Field(20 * 1024 * 1024, gt=0, description="bytes per uploaded image")
    max_image_pixels: int = Field(40_000_000, gt=0, description="pixels per image (decompression-bomb guard)")
    max_job_pixels: int = Field(
        200_000_000, gt=0, description="pixels of all images of one job together (checked before queueing)"
    )
    max_output_side: int = Field(
        2048, ge=64, description="long side of the per-view output maps (larger images are scaled down)"
    )
    min_image_side: int = Field(32, ge=1, description="smallest accepted width/height in pixels")
    max_queue_length: int = Field(100, ge=1, description="queued jobs before POST answers 503")
    retry_after_s: int = Field(30, ge=1, description="Retry-After sent with 503 queue-full")
    rate_limit_per_minute: int = Field(60, ge=1, description="job submissions per key per minute")
    page_size_max: int = Field(100, ge=1, description="largest page of GET /v1/jobs")

    # --- slow clients (per API process)
    header_timeout_s: float = Field(
        10.0, gt=0, description="close a connection whose request line + headers take longer"
    )
    upload_idle_timeout_s: float = Field(
        30.0, gt=0, description="408 and close when an upload sends no data for this long"
    )
    upload_max_s: float = Field(300.0, gt=0, description="408 and close when an upload takes longer")
    keep_alive_s: int = Field(5, ge=1, description="close idle keep-alive connections after this long")
    max_connections: int = Field(
        512, ge=1, description="concurrent connections per API process (more are answered 503)"
    )
    submit_threads: int = Field(
        1,
        ge=1,
        le=64,
        description=(
            "submissions validated and stored at once per API process (the rest wait their turn; the work "
            "is CPU-bound under the GIL, so more only adds contention: docs/benchmarks.md, AVX2 section)"
        ),
    )

    # --- lifecycle
    job_timeout_s: int = Field(600, ge=1, description="RQ job_timeout (hard limit of one job)")
    job_memory_mb: int = Field(
        6144, ge=0, description="memory one job may add to a CPU worker (RLIMIT_AS; 0 = no limit)"
    )
    result_ttl_s: int = Field(
        24 * 3600, ge=60, description="how long records and artifacts of finished jobs live"
    )
    failure_ttl_s: int = Field(7 * 24 * 3600, ge=60, description="how long RQ keeps failed jobs")
    idempotency_ttl_s: int = Field(24 * 3600, ge=60, description="how long an Idempotency-Key is remembered")
    worker_heartbeat_s: float = Field(2.0, gt=0, description="worker heartbeat period")
    worker_ttl_s: float = Field(10.0, gt=0, description="a worker silent this long is dead")
    worker_alive_file: str = Field(
        "", description="touched after every heartbeat written to Redis (a container's health check reads it)"
    )
    reaper_interval_s: float = Field(2.0, gt=0, description="how often dead workers' jobs are looked for")
    cleaner_interval_s: float = Field(300.0, gt=0, description="how often expired artifacts are removed")
    abandoned_retries: int = Field(1, ge=0, le=5, description="re-runs of a job whose worker died")

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, v: object) -> object:
        if isinstance(v, str):
            return [k.strip() for k in v.split(",") if k.strip()]
        return v

    @field_validator("models", mode="before")
    @classmethod
    def _split_names(cls, v: object) -> object:
        if isinstance(v, str):
            return [k.strip() for k in v.split(",") if k.strip()]
        return v

    @field_validator("precision")
    @classmethod
    def _known_precision(cls, v: str) -> str:
        from plana3r_core.model.configs import PRECISIONS  # torch-free

        if v not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}; got {v!r}")
        return v

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.min_images > self.max_images:
            raise ValueError("min_images must be <= max_images")
        for key in self.api_keys:
            if len(key.get_secret_value()) < 16:
                raise ValueError("every API key must be at least 16 characters long")
        return self

    @property
    def key_hashes(self) -> frozenset[str]:
        return frozenset(hash_key(k.get_secret_value()) for k in self.api_keys)

    @property
    def auth_enabled(self) -> bool:
        return bool(self.api_keys) and not self.auth_disabled

    def check_auth_binding(self) -> None:
        """Refuse to run without auth on anything but loopback."""
        if not self.auth_enabled and not is_loopback(self.bind_host):
            raise ValueError(
                f"authentication is off but the API is bound to {self.bind_host!r}: set PLANA3R_API_KEYS "
                "(auth may be off only on a loopback address)"
            )

    @property
    def max_request_bytes(self) -> int:
        """Whole-request cap: every image at its cap plus 1 MiB for the form fields and multipart framing."""
        return self.max_images * self.max_image_bytes + 1024 * 1024


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
