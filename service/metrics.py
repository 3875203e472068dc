"""Prometheus metrics.

Request counts/latencies are measured in the API process (prometheus_client, one registry per app). Job
metrics (durations by stage, outcomes, failures by type) are produced by workers, which may run on other
hosts, so workers add them to Redis hashes and the API's collector reads them back at scrape time; the
queue depth and live workers are read from Redis the same way.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import redis
from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily
from prometheus_client.registry import Collector

logger = logging.getLogger(__name__)

STAGE_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0)


class JobMetricsWriter:
    """Worker side: record one finished job's stage timings and outcome in Redis."""

    def __init__(self, conn: redis.Redis, prefix: str):
        self.r = conn
        self.p = prefix

    def record(self, status: str, timings_ms: dict[str, float] | None, failure_type: str | None) -> None:
        try:
            with self.r.pipeline() as pipe:
                pipe.hincrby(f"{self.p}:metrics:jobs", status, 1)
                if failure_type:
                    pipe.hincrby(f"{self.p}:metrics:failures", failure_type, 1)
                for stage, ms in (timings_ms or {}).items():
                    s = ms / 1000.0
                    key = f"{self.p}:metrics:stage:{stage}"
                    pipe.hincrbyfloat(key, "sum", s)
                    pipe.hincrby(key, "count", 1)
                    for b in STAGE_BUCKETS:
                        if s <= b:
                            pipe.hincrby(key, f"le:{b}", 1)
                    pipe.sadd(f"{self.p}:metrics:stages", stage)
                pipe.execute()
        except redis.RedisError:
            logger.warning("could not record job metrics", exc_info=True)


class RedisJobCollector(Collector):
    """API side: expose what the workers recorded, plus queue depth and live workers."""

    def __init__(
        self,
        get_conn: Callable[[], redis.Redis],
        prefix: str,
        queue_names: Callable[[], list[str]],
        live_workers: Callable[[], int],
    ):
        self.get_conn = get_conn
        self.p = prefix
        self.queue_names = queue_names
        self.live_workers = live_workers

    def collect(self):
        try:
            r = self.get_conn()
            depth = GaugeMetricFamily("plana3r_queue_depth", "jobs waiting in the queue", labels=["queue"])
            for q in self.queue_names():
                depth.add_metric([q], r.llen(f"rq:queue:{q}"))
            yield depth
            yield GaugeMetricFamily(
                "plana3r_workers_alive", "workers with a fresh heartbeat", value=self.live_workers()
            )
            jobs = CounterMetricFamily("plana3r_jobs_finished", "finished jobs by outcome", labels=["status"])
            for k, v in sorted(r.hgetall(f"{self.p}:metrics:jobs").items()):
                jobs.add_metric([k], float(v))
            yield jobs
            fails = CounterMetricFamily(
                "plana3r_job_failures", "failed jobs by problem type", labels=["type"]
            )
            for k, v in sorted(r.hgetall(f"{self.p}:metrics:failures").items()):
                fails.add_metric([k], float(v))
            yield fails
            hist = HistogramMetricFamily("plana3r_job_stage_seconds", "job time by stage", labels=["stage"])
            for stage in sorted(r.smembers(f"{self.p}:metrics:stages")):
                h = r.hgetall(f"{self.p}:metrics:stage:{stage}")
                count = int(h.get("count", 0))
                buckets = [(str(b), int(h.get(f"le:{b}", 0))) for b in STAGE_BUCKETS] + [("+Inf", count)]
                hist.add_metric([stage], buckets, float(h.get("sum", 0.0)))
            yield hist
        except redis.RedisError:
            logger.warning("metrics: Redis unreachable")
            yield GaugeMetricFamily("plana3r_redis_up", "Redis reachable from the API", value=0)
            return
        yield GaugeMetricFamily("plana3r_redis_up", "Redis reachable from the API", value=1)


class RequestMetrics:
    def __init__(self, registry: CollectorRegistry):
        self.requests = Counter(
            "plana3r_http_requests", "HTTP requests", ["method", "route", "status"], registry=registry
        )
        self.latency = Histogram(
            "plana3r_http_request_duration_seconds",
            "HTTP request latency",
            ["method", "route"],
            registry=registry,
            buckets=(0.002, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10),
        )
        self.submissions = Counter(
            "plana3r_jobs_submitted", "jobs accepted by POST /v1/jobs", registry=registry
        )
        self.rejections = Counter(
            "plana3r_submissions_rejected",
            "rejected submissions by problem type",
            ["type"],
            registry=registry,
        )

    def observe(self, method: str, route: str, status: int, started: float) -> None:
        self.requests.labels(method, route, str(status)).inc()
        self.latency.labels(method, route).observe(time.perf_counter() - started)
