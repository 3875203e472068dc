"""Prometheus metrics of the API.

Request counts/latencies are measured in the API process (prometheus_client, one registry per app). Job
metrics (durations by stage, outcomes, failures by type) are produced by workers, which may run on other
hosts, so workers add them to Redis (`jobs.metrics`) and the API's collector reads them back at scrape
time; the queue depth and live workers are read from Redis the same way.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable

import redis
from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily
from prometheus_client.registry import Collector

from jobs.metrics import JobMetricsReader

logger = logging.getLogger(__name__)


class RedisJobCollector(Collector):
    """API side: expose what the workers recorded, plus queue depth and live workers."""

    def __init__(
        self,
        reader: JobMetricsReader,
        queue_depths: Callable[[], dict[str, int]],
        live_workers: Callable[[], int],
        supervisor: Callable[[], tuple[dict[str, int], bool]],
    ):
        self.reader = reader
        self.queue_depths = queue_depths
        self.live_workers = live_workers
        self.supervisor = supervisor

    def collect(self):
        try:
            depth = GaugeMetricFamily("plana3r_queue_depth", "jobs waiting in the queue", labels=["queue"])
            for q, n in self.queue_depths().items():
                depth.add_metric([q], n)
            yield depth
            yield GaugeMetricFamily(
                "plana3r_workers_alive", "workers with a fresh heartbeat", value=self.live_workers()
            )
            jobs = CounterMetricFamily("plana3r_jobs_finished", "finished jobs by outcome", labels=["status"])
            for k, v in self.reader.outcomes().items():
                jobs.add_metric([k], v)
            yield jobs
            fails = CounterMetricFamily(
                "plana3r_job_failures", "failed jobs by problem type", labels=["type"]
            )
            for k, v in self.reader.failures().items():
                fails.add_metric([k], v)
            yield fails
            hist = HistogramMetricFamily("plana3r_job_stage_seconds", "job time by stage", labels=["stage"])
            for h in self.reader.stage_histograms():
                hist.add_metric([h.stage], h.buckets, h.sum_s)
            yield hist
            restarts, degraded = self.supervisor()
            sup = CounterMetricFamily(
                "plana3r_supervisor_restarts",
                "processes `plana3r serve` restarted after they exited",
                labels=["process"],
            )
            for kind in ("api", "worker", "redis"):
                sup.add_metric([kind], float(restarts.get(kind, 0)))
            yield sup
            yield GaugeMetricFamily(
                "plana3r_supervisor_degraded",
                "1 while workers crash-loop and submissions are refused with 503",
                value=float(degraded),
            )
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


def scrape_registry(own: CollectorRegistry) -> CollectorRegistry:
    """What /metrics exposes. With PROMETHEUS_MULTIPROC_DIR set (`plana3r serve --api-workers N`), the
    request metrics of every API process are summed from their files (prometheus-client multiprocess
    mode); otherwise this process's own registry is exposed."""
    if not os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
        return own
    from prometheus_client import multiprocess

    merged = CollectorRegistry()
    multiprocess.MultiProcessCollector(merged)
    return merged
