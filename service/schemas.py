"""Response bodies of the v1 API (what the OpenAPI document describes)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from jobs.manifest import ARTIFACT_LINKS, JOB_STAGES, VIEW_NAMES
from jobs.store import JobRecord

JobStatus = Literal["queued", "running", "succeeded", "failed", "canceled"]


class Problem(BaseModel):
    """RFC 9457 problem details (`application/problem+json`)."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(
        ...,
        description="stable URI naming the error kind",
        examples=["https://plana3r.dev/problems/invalid-intrinsics"],
    )
    title: str
    status: int
    detail: str
    instance: str | None = None


class JobProgress(BaseModel):
    stage: str | None = Field(None, description=", ".join(("queued", *JOB_STAGES, "done")))
    fraction: float = Field(..., ge=0, le=1, description="overall progress 0..1")


# one link per view image of the manifest (segmentation, labels, depth, normal)
ViewLinks = create_model("ViewLinks", **{name: (str, ...) for name in VIEW_NAMES})  # type: ignore[call-overload]


class JobLinks(BaseModel):
    self: str
    result: str | None = None
    scene_glb: str | None = None
    scene_textured_glb: str | None = None
    primitives_ply: str | None = None
    colmap_zip: str | None = None
    nerfstudio_zip: str | None = None
    pointcloud_ply: str | None = None
    scene_usdz: str | None = None
    layout_json: str | None = None
    floorplan_svg: str | None = None
    floorplan_dxf: str | None = None
    views: list[ViewLinks] = Field(default_factory=list)  # type: ignore[valid-type]


class JobPublic(BaseModel):
    id: str
    status: JobStatus
    model: str
    n_images: int
    progress: JobProgress
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    cancel_requested: bool = False
    attempts: int = Field(
        0, description="times a worker started this job (a job whose worker died is re-run)"
    )
    error: Problem | None = Field(None, description="why the job failed (problem details)")
    timings_ms: dict[str, float] | None = None
    links: JobLinks

    @classmethod
    def from_record(cls, rec: JobRecord, artifacts: list[str] | None = None) -> JobPublic:
        base = f"/v1/jobs/{rec.id}"
        links = JobLinks(self=base)
        if rec.status == "succeeded":
            have = set(artifacts or [])
            for name, (field_name, path) in ARTIFACT_LINKS.items():
                if name in have:
                    setattr(links, field_name, f"{base}/{path}")
            for k in range(rec.n_images):
                if any(a.startswith(f"views/{k}/") for a in have):
                    v = f"{base}/views/{k}"
                    links.views.append(ViewLinks(**{n: f"{v}/{n}.png" for n in VIEW_NAMES}))
        return cls(
            id=rec.id,
            status=rec.status,  # type: ignore[arg-type]
            model=rec.model,
            n_images=rec.n_images,
            progress=JobProgress(stage=rec.stage, fraction=min(max(rec.fraction, 0.0), 1.0)),
            created_at=_dt(rec.created_at),
            started_at=_dt(rec.started_at),
            finished_at=_dt(rec.finished_at),
            cancel_requested=rec.cancel_requested,
            attempts=rec.attempts,
            error=Problem.model_validate(rec.error) if rec.error else None,
            timings_ms=rec.timings_ms,
            links=links,
        )


class JobList(BaseModel):
    data: list[JobPublic]
    next_cursor: str | None = Field(None, description="pass as `cursor` to get the next (older) page")


class ModelInfo(BaseModel):
    name: str
    predicts_fov: bool = Field(
        ...,
        description="the model predicts its field of view (used for a view without given or EXIF intrinsics; "
        "other models use the prior)",
    )


class ModelList(BaseModel):
    data: list[ModelInfo]
    auth: bool = Field(..., description="whether this server requires an API key")


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Ready(BaseModel):
    ready: bool
    redis: bool
    workers: int = Field(..., description="live workers ready to run jobs")
    models: dict[str, int] = Field(
        default_factory=dict,
        description="ready workers per model this server accepts (0: jobs for that model wait in its "
        "queue until a worker for it starts)",
    )
    backends: dict[str, int] = Field(
        default_factory=dict,
        description="ready workers per backend: `real` runs the model; `simulated` is a stand-in without one",
    )
    ext_loaded: int = Field(0, description="ready workers that loaded the native extension")
    precisions: dict[str, int] = Field(
        default_factory=dict,
        description="ready workers per network precision (PLANA3R_PRECISION: fp32, bf16, int8)",
    )
    detail: str | None = None


def _dt(ts: float | None) -> Any:
    return None if ts is None else datetime.fromtimestamp(ts, tz=UTC)


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` entries for problem+json errors."""
    desc = {
        400: "Bad request",
        401: "Missing or invalid API key",
        404: "Not found (or not yours)",
        409: "Conflict",
        413: "Upload too large",
        415: "Unsupported media type",
        422: "Invalid input",
        429: "Rate limited (see Retry-After)",
        500: "Internal error",
        503: "Unavailable (see Retry-After)",
    }
    return {
        s: {
            "model": Problem,
            "description": desc.get(s, "Error"),
            "content": {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
        for s in statuses
    }
