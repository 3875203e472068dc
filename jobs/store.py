"""Job records in Redis: the source of truth for a job's status, shared by the API and the workers.

RQ only carries the job id to a worker; everything users see (owner, status, progress, error, timestamps)
lives in one Redis hash per job, written through this module. Status changes are compare-and-set Lua
scripts, so a cancel and a worker's start cannot both win.

This class owns every key below; nothing else names them (job metrics: `jobs.metrics`; RQ's own keys: RQ).

Keys (prefix `P` = settings.queue_prefix):
    P:job:{id}                hash   the record (TTL: result_ttl after it finishes)
    P:owner:{owner}:jobs      zset   job ids of one key, score = created_at in ms (newest first listing)
    P:idem:{owner}:{sha}      string {"job_id", "fingerprint"} of an Idempotency-Key
    P:running                 set    ids of running jobs (watched by the reaper)
    P:worker:{name}           hash   a live worker's heartbeat (TTL worker_ttl)
    P:expiry                  zset   job id -> unix time its artifacts may be removed
    P:rate:{owner}:{minute}   string submissions of one key in one minute (TTL 120 s)
    P:lock:{name}             string a housekeeping lock (reaper, cleaner)
    P:supervisor:restarts     hash   processes `plana3r serve` restarted, by kind (api, worker, redis)
    P:supervisor:degraded     string why submissions are refused now (workers crash-looping; short TTL)
"""

from __future__ import annotations

import json
import re
import secrets
import string
import time
from dataclasses import dataclass
from typing import Any

import redis

JOB_ID_RE = re.compile(r"^[A-Za-z0-9_-]{20,64}$")
STATUSES = ("queued", "running", "succeeded", "failed", "canceled")
FINISHED = ("succeeded", "failed", "canceled")

# Set status to ARGV[1] if the current status is one of ARGV[2] (comma list); then HSET the remaining
# ARGV pairs. Returns the previous status, or false when the record is missing / the guard failed.
_CAS = """
local cur = redis.call('HGET', KEYS[1], 'status')
if not cur then return false end
local ok = false
for s in string.gmatch(ARGV[2], '[^,]+') do if s == cur then ok = true end end
if not ok then return false end
redis.call('HSET', KEYS[1], 'status', ARGV[1])
for i = 3, #ARGV, 2 do redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1]) end
return cur
"""

_UPDATE = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
for i = 1, #ARGV, 2 do redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1]) end
return 1
"""

# Progress write + cancel-flag read in one round trip. Returns -1 when the record is gone, else the flag.
_PROGRESS = """
if redis.call('EXISTS', KEYS[1]) == 0 then return -1 end
redis.call('HSET', KEYS[1], 'stage', ARGV[1], 'fraction', ARGV[2], 'updated_at', ARGV[3])
if redis.call('HGET', KEYS[1], 'cancel') == '1' then return 1 end
return 0
"""


_ALNUM = string.ascii_letters + string.digits


def new_job_id() -> str:
    """An alphanumeric character, then 144 random bits URL-safe: unguessable, safe as a folder name, and
    never starting with '-' (which command lines would take for an option)."""
    return secrets.choice(_ALNUM) + secrets.token_urlsafe(18)


def valid_job_id(job_id: str) -> bool:
    return bool(JOB_ID_RE.match(job_id))


@dataclass
class JobRecord:
    id: str
    owner: str
    status: str
    created_at: float
    model: str
    n_images: int
    options: dict[str, Any]
    stage: str | None = None
    fraction: float = 0.0
    started_at: float | None = None
    finished_at: float | None = None
    updated_at: float | None = None
    error: dict[str, Any] | None = None
    worker: str | None = None
    attempts: int = 0
    cancel_requested: bool = False
    compute_ms: float | None = None
    fingerprint: str = ""
    timings_ms: dict[str, float] | None = None

    @classmethod
    def from_hash(cls, h: dict[str, str]) -> JobRecord:
        def f(name: str) -> float | None:
            v = h.get(name)
            return float(v) if v not in (None, "") else None

        return cls(
            id=h["id"],
            owner=h["owner"],
            status=h["status"],
            created_at=float(h["created_at"]),
            model=h.get("model", ""),
            n_images=int(h.get("n_images", 0)),
            options=json.loads(h.get("options") or "{}"),
            stage=h.get("stage") or None,
            fraction=float(h.get("fraction") or 0.0),
            started_at=f("started_at"),
            finished_at=f("finished_at"),
            updated_at=f("updated_at"),
            error=json.loads(h["error"]) if h.get("error") else None,
            worker=h.get("worker") or None,
            attempts=int(h.get("attempts") or 0),
            cancel_requested=h.get("cancel") == "1",
            compute_ms=f("compute_ms"),
            fingerprint=h.get("fingerprint", ""),
            timings_ms=json.loads(h["timings_ms"]) if h.get("timings_ms") else None,
        )


class JobStore:
    """All reads and writes of job records, workers' heartbeats and idempotency keys."""

    def __init__(self, conn: redis.Redis, prefix: str = "plana3r"):
        self._r = conn
        self.p = prefix
        self._cas = conn.register_script(_CAS)
        self._update = conn.register_script(_UPDATE)
        self._progress = conn.register_script(_PROGRESS)

    # ---- keys
    def job_key(self, job_id: str) -> str:
        return f"{self.p}:job:{job_id}"

    def owner_key(self, owner: str) -> str:
        return f"{self.p}:owner:{owner}:jobs"

    @property
    def running_key(self) -> str:
        return f"{self.p}:running"

    @property
    def expiry_key(self) -> str:
        return f"{self.p}:expiry"

    def worker_key(self, name: str) -> str:
        return f"{self.p}:worker:{name}"

    def _idem_key(self, owner: str, key_sha: str) -> str:
        return f"{self.p}:idem:{owner}:{key_sha}"

    def _rate_key(self, owner: str, window: int) -> str:
        return f"{self.p}:rate:{owner}:{window}"

    def _lock_key(self, name: str) -> str:
        return f"{self.p}:lock:{name}"

    @property
    def redis(self) -> redis.Redis:
        """The connection (for pipelines that write a record together with RQ's enqueue)."""
        return self._r

    # ---- records
    def create(self, rec: JobRecord, ttl_s: int, pipe: Any = None) -> None:
        """Write a new record (into `pipe` when given: the caller executes it, e.g. with the enqueue)."""
        fields = {
            "id": rec.id,
            "owner": rec.owner,
            "status": rec.status,
            "created_at": repr(rec.created_at),
            "updated_at": repr(rec.created_at),
            "model": rec.model,
            "n_images": str(rec.n_images),
            "options": json.dumps(rec.options, sort_keys=True),
            "stage": "queued",
            "fraction": "0",
            "attempts": "0",
            "fingerprint": rec.fingerprint,
        }
        own = pipe is None
        p = self._r.pipeline() if own else pipe
        p.hset(self.job_key(rec.id), mapping=fields)
        p.expire(self.job_key(rec.id), ttl_s)
        p.zadd(self.owner_key(rec.owner), {rec.id: int(rec.created_at * 1000)})
        p.expire(self.owner_key(rec.owner), ttl_s)
        p.zadd(self.expiry_key, {rec.id: rec.created_at + ttl_s})
        if own:
            p.execute()
            p.reset()

    def get(self, job_id: str) -> JobRecord | None:
        if not valid_job_id(job_id):
            return None
        h = self._r.hgetall(self.job_key(job_id))
        if not h or "id" not in h:
            return None
        return JobRecord.from_hash(h)

    def get_owned(self, job_id: str, owner: str) -> JobRecord | None:
        rec = self.get(job_id)
        if rec is None or not secrets.compare_digest(rec.owner, owner):
            return None
        return rec

    def transition(self, job_id: str, new: str, allowed_from: tuple[str, ...], **fields: Any) -> str | None:
        """Compare-and-set the status; returns the previous status, or None when the guard failed."""
        argv: list[str] = [new, ",".join(allowed_from)]
        fields.setdefault("updated_at", time.time())
        for k, v in fields.items():
            argv += [k, _enc(v)]
        prev = self._cas(keys=[self.job_key(job_id)], args=argv)
        return prev if prev else None

    def update(self, job_id: str, **fields: Any) -> None:
        """Plain field update (progress), only if the record still exists."""
        fields.setdefault("updated_at", time.time())
        argv: list[str] = []
        for k, v in fields.items():
            argv += [k, _enc(v)]
        self._update(keys=[self.job_key(job_id)], args=argv)

    def set_ttl(self, job_id: str, ttl_s: int) -> None:
        with self._r.pipeline() as pipe:
            pipe.expire(self.job_key(job_id), ttl_s)
            pipe.zadd(self.expiry_key, {job_id: time.time() + ttl_s})
            pipe.execute()

    def progress(self, job_id: str, stage: str, fraction: float) -> bool:
        """Record progress; returns True when a cancel was requested (or the record was deleted)."""
        flag = self._progress(keys=[self.job_key(job_id)], args=[stage, repr(fraction), repr(time.time())])
        return int(flag) != 0

    def request_cancel(self, job_id: str) -> None:
        self._r.hset(self.job_key(job_id), mapping={"cancel": "1", "updated_at": repr(time.time())})

    def cancel_requested(self, job_id: str) -> bool:
        return self._r.hget(self.job_key(job_id), "cancel") == "1"

    def delete(self, job_id: str, owner: str) -> None:
        with self._r.pipeline() as pipe:
            pipe.delete(self.job_key(job_id))
            pipe.zrem(self.owner_key(owner), job_id)
            pipe.srem(self.running_key, job_id)
            pipe.execute()

    def list_owned(
        self, owner: str, limit: int, before: tuple[int, str] | None
    ) -> tuple[list[JobRecord], bool]:
        """Newest first; `before` = (score, id) of the previous page's last item. Returns (page, more)."""
        key = self.owner_key(owner)
        out: list[JobRecord] = []
        max_score: str = "+inf" if before is None else str(before[0])
        offset = 0
        while len(out) <= limit:
            batch = self._r.zrevrangebyscore(
                key, max_score, "-inf", start=offset, num=limit + 1, withscores=True
            )
            if not batch:
                break
            offset += len(batch)
            ids = []
            for member, score in batch:
                if before is not None and int(score) == before[0] and member >= before[1]:
                    continue  # same millisecond as the cursor: members are ordered descending by id too
                ids.append(member)
            if not ids:
                continue
            with self._r.pipeline() as pipe:
                for jid in ids:
                    pipe.hgetall(self.job_key(jid))
                hashes = pipe.execute()
            for jid, h in zip(ids, hashes, strict=True):
                if not h or "id" not in h:
                    self._r.zrem(key, jid)  # record expired
                    continue
                out.append(JobRecord.from_hash(h))
                if len(out) > limit:
                    break
        more = len(out) > limit
        return out[:limit], more

    # ---- running set, expiry, locks, rate counters
    def queue_ids_running(self) -> list[str]:
        return sorted(self._r.smembers(self.running_key))

    def mark_running(self, job_id: str) -> None:
        self._r.sadd(self.running_key, job_id)

    def clear_running(self, job_id: str) -> None:
        self._r.srem(self.running_key, job_id)

    def expired_ids(self, now: float, limit: int = 500) -> list[str]:
        return list(self._r.zrangebyscore(self.expiry_key, "-inf", now, start=0, num=limit))

    def forget_expiry(self, job_id: str) -> None:
        self._r.zrem(self.expiry_key, job_id)

    def try_lock(self, name: str, ttl_ms: int) -> bool:
        """Take the housekeeping lock `name` for `ttl_ms` unless another process holds it."""
        return bool(self._r.set(self._lock_key(name), "1", nx=True, px=max(1, int(ttl_ms))))

    def count_submission(self, owner: str, window: int) -> int:
        """Count one submission of `owner` in minute `window`; returns the count so far."""
        key = self._rate_key(owner, window)
        with self._r.pipeline(transaction=False) as pipe:
            pipe.incr(key)
            pipe.expire(key, 120)
            count, _ = pipe.execute()
        return int(count)

    # ---- the supervisor (`plana3r serve`)
    def count_restart(self, kind: str) -> None:
        self._r.hincrby(f"{self.p}:supervisor:restarts", kind, 1)

    def restarts(self) -> dict[str, int]:
        return {k: int(v) for k, v in self._r.hgetall(f"{self.p}:supervisor:restarts").items()}

    def set_degraded(self, reason: str, ttl_s: float) -> None:
        self._r.set(f"{self.p}:supervisor:degraded", reason, px=max(1, int(ttl_s * 1000)))

    def clear_degraded(self) -> None:
        self._r.delete(f"{self.p}:supervisor:degraded")

    def degraded(self) -> str | None:
        """Why the supervisor says no job can run now (None: it does not say so)."""
        return self._r.get(f"{self.p}:supervisor:degraded")

    def redis_uptime_s(self) -> float:
        """Seconds since Redis started (0 when it cannot be read)."""
        try:
            return float(self._r.info("server").get("uptime_in_seconds", 1e9))
        except (redis.RedisError, ValueError):
            return 0.0

    # ---- idempotency
    def idem_claim(self, owner: str, key_sha: str, job_id: str, fingerprint: str, ttl_s: int) -> dict | None:
        """Claim the key for `job_id`; returns None when claimed, else the earlier claim."""
        k = self._idem_key(owner, key_sha)
        value = json.dumps({"job_id": job_id, "fingerprint": fingerprint})
        if self._r.set(k, value, nx=True, ex=ttl_s):
            return None
        raw = self._r.get(k)
        return json.loads(raw) if raw else {"job_id": "", "fingerprint": ""}

    def idem_release(self, owner: str, key_sha: str) -> None:
        self._r.delete(self._idem_key(owner, key_sha))

    # ---- workers
    def heartbeat(self, name: str, info: dict[str, Any], ttl_s: float) -> None:
        key = self.worker_key(name)
        with self._r.pipeline() as pipe:
            pipe.hset(key, mapping={k: _enc(v) for k, v in info.items()})
            pipe.pexpire(key, int(ttl_s * 1000))
            pipe.execute()

    def worker_gone(self, name: str) -> None:
        self._r.delete(self.worker_key(name))

    def worker_alive(self, name: str) -> bool:
        return bool(self._r.exists(self.worker_key(name)))

    def set_current_job(self, name: str, job_id: str) -> None:
        """Say in worker `name`'s heartbeat which job it runs now ("" = none)."""
        self._r.hset(self.worker_key(name), "current_job", job_id)

    def worker_current_job(self, name: str) -> str | None:
        """The job worker `name` last said it runs (None: no heartbeat or no such field)."""
        return self._r.hget(self.worker_key(name), "current_job")

    def live_workers(self) -> list[dict[str, str]]:
        out = []
        for key in self._r.scan_iter(match=f"{self.p}:worker:*", count=200):
            h = self._r.hgetall(key)
            if h:
                out.append(h)
        return out


def _enc(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, dict | list):
        return json.dumps(v, sort_keys=True)
    return str(v)
