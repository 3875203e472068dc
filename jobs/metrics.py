"""Job metrics in Redis: written by workers (which may run on other hosts), read back by the API's
Prometheus collector at scrape time. This module owns the `P:metrics:*` keys.

    P:metrics:jobs           hash   finished jobs by outcome (status -> count)
    P:metrics:failures       hash   failed jobs by problem type (slug -> count)
    P:metrics:stages         set    stage names seen
    P:metrics:stage:{stage}  hash   sum, count and cumulative `le:{bucket}` counts of stage seconds
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import redis

logger = logging.getLogger(__name__)

STAGE_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0)


@dataclass
class StageHistogram:
    stage: str
    buckets: list[tuple[str, int]]  # (upper bound, cumulative count), the last one "+Inf"
    sum_s: float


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


class JobMetricsReader:
    """API side: what the workers recorded (raises redis.RedisError when Redis is unreachable)."""

    def __init__(self, conn: redis.Redis, prefix: str):
        self.r = conn
        self.p = prefix

    def outcomes(self) -> dict[str, float]:
        return {k: float(v) for k, v in sorted(self.r.hgetall(f"{self.p}:metrics:jobs").items())}

    def failures(self) -> dict[str, float]:
        return {k: float(v) for k, v in sorted(self.r.hgetall(f"{self.p}:metrics:failures").items())}

    def stage_histograms(self) -> list[StageHistogram]:
        out = []
        for stage in sorted(self.r.smembers(f"{self.p}:metrics:stages")):
            h = self.r.hgetall(f"{self.p}:metrics:stage:{stage}")
            count = int(h.get("count", 0))
            buckets = [(str(b), int(h.get(f"le:{b}", 0))) for b in STAGE_BUCKETS] + [("+Inf", count)]
            out.append(StageHistogram(stage, buckets, float(h.get("sum", 0.0))))
        return out
