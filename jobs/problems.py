"""RFC 9457 problem kinds: one stable `type` URI per error kind, shared by the API (HTTP answers) and the
worker (a failed job's `error`). The FastAPI handlers that emit them live in `service.problems`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

PROBLEM_MEDIA_TYPE = "application/problem+json"
TYPE_BASE = "https://plana3r.dev/problems/"


@dataclass(frozen=True)
class ProblemKind:
    slug: str
    status: int
    title: str

    @property
    def type(self) -> str:
        return TYPE_BASE + self.slug


KINDS: dict[str, ProblemKind] = {
    k.slug: k
    for k in [
        ProblemKind("bad-request", 400, "Malformed request"),
        ProblemKind("unauthorized", 401, "Missing or invalid API key"),
        ProblemKind("job-not-found", 404, "Job not found"),
        ProblemKind("artifact-not-found", 404, "Artifact not found"),
        ProblemKind("not-found", 404, "Not found"),
        ProblemKind("method-not-allowed", 405, "Method not allowed"),
        ProblemKind("request-timeout", 408, "The upload was too slow"),
        ProblemKind("job-not-finished", 409, "Job has no result yet"),
        ProblemKind(
            "idempotency-in-progress", 409, "A request with this Idempotency-Key is still being handled"
        ),
        ProblemKind("payload-too-large", 413, "Upload too large"),
        ProblemKind("image-too-large", 413, "Image has too many pixels"),
        ProblemKind("job-too-large", 413, "Job has too many pixels"),
        ProblemKind("unsupported-media-type", 415, "Unsupported media type"),
        ProblemKind("invalid-image", 422, "Image cannot be used"),
        ProblemKind("invalid-image-count", 422, "Wrong number of images"),
        ProblemKind("invalid-intrinsics", 422, "Invalid intrinsics"),
        ProblemKind("invalid-options", 422, "Invalid options"),
        ProblemKind("invalid-request", 422, "Invalid request"),
        ProblemKind("invalid-cursor", 422, "Invalid pagination cursor"),
        ProblemKind("idempotency-key-reused", 422, "Idempotency-Key reused with a different payload"),
        ProblemKind("rate-limited", 429, "Too many requests"),
        ProblemKind("internal-error", 500, "Internal server error"),
        ProblemKind("queue-full", 503, "Queue is full"),
        ProblemKind("service-unavailable", 503, "Service unavailable"),
        # failures of a job (in the job body's `error`, never an HTTP response)
        ProblemKind("job-failed", 500, "Reconstruction failed"),
        ProblemKind("worker-lost", 500, "The worker running this job stopped"),
        ProblemKind("job-timeout", 500, "Reconstruction took too long"),
        ProblemKind("job-memory", 500, "Reconstruction needed too much memory"),
        ProblemKind("inputs-missing", 500, "The job's inputs are gone"),
    ]
}


def problem_body(slug: str, detail: str, instance: str | None = None, **extra: Any) -> dict[str, Any]:
    kind = KINDS[slug]
    body: dict[str, Any] = {"type": kind.type, "title": kind.title, "status": kind.status, "detail": detail}
    if instance:
        body["instance"] = instance
    body.update(extra)
    return body
