"""`/v1/jobs`: submit, read, list, cancel/delete, and download artifacts."""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import logging
import time
from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated

from anyio import to_thread
from fastapi import APIRouter, Header, Path, Query, Request, Response
from fastapi.responses import FileResponse, JSONResponse
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.formparsers import MultiPartException

from jobs import lifecycle
from jobs.manifest import ARTIFACT_FILES, VIEW_NAMES, predicts_fov
from jobs.settings import Settings
from jobs.store import FINISHED, JobRecord, new_job_id
from plana3r_core.options import ReconstructOptions
from service.deps import AppState, OwnerDep, StateDep, check_rate, get_state
from service.limits import BodyTooLargeError
from service.multipart import FilePartTooLargeError, UploadStalledError, parse_form
from service.problems import ProblemError
from service.schemas import JobList, JobPublic, ModelInfo, ModelList, problem_responses
from service.uploads import (
    ImageIn,
    check_image,
    check_scale_hint,
    parse_intrinsics,
    parse_options,
    read_limited,
)

logger = logging.getLogger(__name__)

router = APIRouter(prefix="/v1", tags=["jobs"])

JobId = Annotated[
    str,
    Path(
        min_length=20,
        max_length=64,
        pattern=r"^[A-Za-z0-9_-]+$",
        description="the job id returned by POST /v1/jobs",
    ),
]

MULTIPART_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["images"],
                    "properties": {
                        "images": {
                            "type": "array",
                            "items": {"type": "string", "format": "binary"},
                            "description": "2-16 JPEG/PNG/WebP/HEIC files (repeat the field), in view order",
                        },
                        "intrinsics": {
                            "type": "string",
                            "description": (
                                'JSON: one {"fx","fy","cx","cy"} object for all images, or a list with one '
                                "per image (null: found by the server), in pixels of the upright images "
                                "(EXIF orientation applied). Optional: without it each view's K comes from "
                                "its EXIF, else the model's field of view or the prior (docs/api.md)."
                            ),
                        },
                        "options": {
                            "type": "string",
                            "description": ('JSON ReconstructOptions, e.g. {"model": "tiny", "g_th": 0.5}'),
                        },
                    },
                },
                "encoding": {"images": {"contentType": "image/jpeg, image/png, image/webp, image/heic"}},
            }
        },
    }
}


def _job_response(state: AppState, rec: JobRecord, status_code: int = 200, **headers: str) -> JSONResponse:
    artifacts = state.results.list_artifacts(rec.id) if rec.status == "succeeded" else None
    body = JobPublic.from_record(rec, artifacts).model_dump(mode="json")
    return JSONResponse(body, status_code=status_code, headers=headers or None)


@router.post(
    "/jobs",
    status_code=202,
    response_model=JobPublic,
    summary="Submit a reconstruction job",
    openapi_extra=MULTIPART_BODY,
    responses={
        202: {
            "description": "Accepted; poll the `Location`",
            "headers": {"Location": {"schema": {"type": "string"}, "description": "the job's URL"}},
        },
        200: {"model": JobPublic, "description": "Idempotent replay: the job created earlier with this key"},
        **problem_responses(401, 409, 413, 415, 422, 429, 503),
    },
)
async def submit_job(
    request: Request,
    owner: OwnerDep,
    idempotency_key: Annotated[
        str | None,
        Header(
            max_length=255,
            description=("same key + same payload returns the same job; same key + another payload is 422"),
        ),
    ] = None,
) -> JSONResponse:
    """Validate the upload, store it and queue a reconstruction."""
    state = get_state(request)
    settings = state.settings
    ctype = request.headers.get("content-type", "")
    if not ctype.lower().startswith("multipart/form-data"):
        raise ProblemError("unsupported-media-type", "send multipart/form-data with 'images' file fields")
    try:
        form = await parse_form(
            request,
            max_file_bytes=settings.max_image_bytes,
            max_files=settings.max_images + 1,
            max_fields=16,
            max_part_size=1024 * 1024,
            idle_timeout_s=settings.upload_idle_timeout_s,
            max_upload_s=settings.upload_max_s,
        )
    except BodyTooLargeError as exc:
        raise ProblemError("payload-too-large", str(exc)) from None
    except FilePartTooLargeError as exc:  # cut off while streaming, not after receiving it whole
        raise ProblemError("payload-too-large", exc.message, limit=exc.limit, index=exc.index) from None
    except UploadStalledError as exc:
        logger.info("upload closed: %s", exc)
        raise ProblemError("request-timeout", str(exc), headers={"Connection": "close"}) from None
    except MultiPartException as exc:
        raise ProblemError("invalid-request", f"malformed multipart body: {exc.message}") from None
    except StarletteHTTPException as exc:  # inside an app, Starlette re-raises multipart errors as a 400
        raise ProblemError("invalid-request", f"malformed multipart body: {exc.detail}") from None
    try:
        files = form.getlist("images")
        unknown = set(form.keys()) - {"images", "intrinsics", "options"}
        if unknown:
            raise ProblemError("invalid-request", f"unknown form fields: {sorted(unknown)}")
        if any(not isinstance(f, UploadFile) for f in files):
            raise ProblemError("invalid-request", "'images' must be file fields")
        fields: dict[str, str | None] = {}
        for name in ("intrinsics", "options"):
            vals = form.getlist(name)
            if len(vals) > 1 or any(not isinstance(v, str) for v in vals):
                raise ProblemError("invalid-request", f"'{name}' must be one text field")
            fields[name] = vals[0] if vals else None  # type: ignore[assignment]
        # one thread-pool hop for all the blocking work (rate limit, decode checks, file writes, Redis),
        # at most `submit_threads` at once per process: the rest wait here, on the event loop
        return await to_thread.run_sync(
            _submit, state, owner, files, fields, idempotency_key, limiter=state.submit_limiter
        )
    finally:
        await form.close()


@dataclass
class Upload:
    """A validated submission: what is stored and queued."""

    images: list[ImageIn]
    intrinsics: list[dict | None] | None
    options: ReconstructOptions
    fingerprint: str


def _submit(
    state: AppState,
    owner: str,
    files: list[UploadFile],
    fields: dict[str, str | None],
    idem_key: str | None,
) -> JSONResponse:
    """rate limit -> validate -> fingerprint -> idempotent replay? -> store inputs -> record + enqueue."""
    # the rate limit comes before any image is decoded (the multipart body is parsed by then: a malformed
    # request is refused as such whatever the rate)
    check_rate(state, owner)
    _check_workers_running(state)
    upload = _validate(state.settings, files, fields)
    key_sha = hashlib.sha256(idem_key.encode()).hexdigest() if idem_key else None
    job_id = new_job_id()
    if key_sha:
        replay = _idempotent_replay(state, owner, key_sha, job_id, upload.fingerprint)
        if replay is not None:
            return replay
    try:
        rec = _store_and_enqueue(state, owner, job_id, upload)
    except BaseException:
        if key_sha:
            state.store.idem_release(owner, key_sha)
        raise
    state.metrics.submissions.inc()
    logger.info("job %s queued: %d images, model %s", job_id, rec.n_images, rec.model)
    return _job_response(state, rec, 202, Location=f"/v1/jobs/{job_id}")


def _check_workers_running(state: AppState) -> None:
    """503 while the supervisor says the workers are crash-looping (a queued job would only wait)."""
    reason = state.store.degraded()
    if reason:
        state.metrics.rejections.labels("service-unavailable").inc()
        raise ProblemError(
            "service-unavailable",
            f"{reason}; retry later",
            headers={"Retry-After": str(state.settings.retry_after_s)},
        )


def _validate(settings: Settings, files: list[UploadFile], fields: dict[str, str | None]) -> Upload:
    """Image count, options, every image (format, size, pixels, decode), intrinsics; then the fingerprint."""
    n = len(files)
    if not settings.min_images <= n <= settings.max_images:
        raise ProblemError(
            "invalid-image-count", f"{n} images sent; send {settings.min_images} to {settings.max_images}"
        )
    options = parse_options(fields["options"], settings)
    images = [
        check_image(read_limited(f.file, settings.max_image_bytes, k), f.content_type, k, settings)
        for k, f in enumerate(files)
    ]
    _check_job_pixels(images, settings.max_job_pixels)
    _check_network_fit(images, options.model)
    intrinsics = parse_intrinsics(fields["intrinsics"], images)
    check_scale_hint(options, images)
    fp = hashlib.sha256()
    for img in images:
        fp.update(hashlib.sha256(img.data).digest())
    fp.update(json.dumps([intrinsics, options.model_dump(mode="json")], sort_keys=True).encode())
    return Upload(images, intrinsics, options, fp.hexdigest())


def _check_job_pixels(images: list[ImageIn], limit: int) -> None:
    """The per-job pixel budget: a job's cost in the worker grows with its total pixels."""
    total = sum(img.width * img.height for img in images)
    if total > limit:
        raise ProblemError(
            "job-too-large",
            f"the {len(images)} images have {total} pixels together, more than the {limit} a job may have; "
            "send fewer or smaller images",
            pixels=total,
            limit=limit,
        )


def _check_network_fit(images: list[ImageIn], model: str) -> None:
    """Every image must crop to a usable network input of `model` (not too small or too elongated)."""
    from plana3r_core.inputs.preprocess import plan_geometry
    from plana3r_core.model.configs import get_config

    try:
        cfg = get_config(model)
    except ValueError:
        return  # a model outside the registry: its worker checks
    for k, img in enumerate(images):
        try:
            plan_geometry(img.height, img.width, cfg.long_side, cfg.patch_size)
        except ValueError as exc:
            raise ProblemError("invalid-image", f"image {k}: {exc}", index=k) from None


def _idempotent_replay(
    state: AppState, owner: str, key_sha: str, job_id: str, fingerprint: str
) -> JSONResponse | None:
    """Claim the Idempotency-Key for `job_id`; when an earlier request holds it, answer with its job."""
    earlier = state.store.idem_claim(owner, key_sha, job_id, fingerprint, state.settings.idempotency_ttl_s)
    if earlier is None:
        return None
    if earlier["fingerprint"] != fingerprint:
        raise ProblemError("idempotency-key-reused", "this Idempotency-Key was used with a different payload")
    rec = state.store.get_owned(earlier["job_id"], owner)
    if rec is None:
        raise ProblemError(
            "idempotency-in-progress",
            "the first request with this key is still being handled; retry shortly",
            headers={"Retry-After": "1"},
        )
    return _job_response(state, rec, 200, Location=f"/v1/jobs/{rec.id}", **{"Idempotent-Replayed": "true"})


def _store_and_enqueue(state: AppState, owner: str, job_id: str, upload: Upload) -> JobRecord:
    """Write the inputs to the result store, then the record and the queue entry in one transaction that
    also checks the queue length; on any failure nothing is left behind."""
    settings = state.settings
    opts = upload.options.model_dump(mode="json")
    _write_inputs(state, job_id, upload, opts)
    rec = JobRecord(
        id=job_id,
        owner=owner,
        status="queued",
        created_at=time.time(),
        model=upload.options.model,
        n_images=len(upload.images),
        options=opts,
        fingerprint=upload.fingerprint,
        stage="queued",
    )
    retry = {"Retry-After": str(settings.retry_after_s)}
    try:
        lifecycle.submit(state.store, state.raw, settings, rec)
    except lifecycle.QueueFullError:
        state.results.remove(job_id)
        state.metrics.rejections.labels("queue-full").inc()
        detail = f"{settings.max_queue_length} jobs are waiting; retry later"
        raise ProblemError("queue-full", detail, headers=retry) from None
    except lifecycle.QueueBusyError:
        state.results.remove(job_id)
        raise ProblemError("service-unavailable", "the queue is busy; retry shortly", headers=retry) from None
    except BaseException:
        state.results.remove(job_id)
        raise
    return rec


def _write_inputs(state: AppState, job_id: str, upload: Upload, opts: dict) -> None:
    request = {
        "intrinsics": upload.intrinsics,
        "options": opts,
        "sizes": [[img.width, img.height] for img in upload.images],
    }
    try:
        state.results.write_inputs(job_id, [(img.data, img.ext) for img in upload.images], request)
    except OSError as exc:  # the result store is full, read-only or gone: nothing was queued
        logger.error("job %s: cannot store the inputs: %s", job_id, exc)
        why = exc.strerror or type(exc).__name__
        raise ProblemError(
            "service-unavailable",
            f"the result store cannot take uploads now ({why}); retry later",
            headers={"Retry-After": str(state.settings.retry_after_s)},
        ) from None


def _encode_cursor(rec: JobRecord) -> str:
    raw = f"{int(rec.created_at * 1000)}:{rec.id}".encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _decode_cursor(cursor: str) -> tuple[int, str]:
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        score, job_id = raw.split(":", 1)
        return int(score), job_id
    except (ValueError, binascii.Error, UnicodeDecodeError):
        raise ProblemError("invalid-cursor", "the cursor is not one this server gave out") from None


@router.get(
    "/jobs",
    response_model=JobList,
    summary="List your jobs, newest first",
    responses=problem_responses(401, 422),
)
def list_jobs(
    state: StateDep,
    owner: OwnerDep,
    response: Response,
    limit: Annotated[int, Query(ge=1, le=100, description="page size")] = 20,
    cursor: Annotated[
        str | None, Query(max_length=200, description="`next_cursor` of the previous page")
    ] = None,
) -> JobList:
    """The caller's jobs, newest first, with cursor pagination (also as an RFC 8288 `Link` header)."""
    before = _decode_cursor(cursor) if cursor else None
    recs, more = state.store.list_owned(owner, min(limit, state.settings.page_size_max), before)
    page = [
        JobPublic.from_record(r, state.results.list_artifacts(r.id) if r.status == "succeeded" else None)
        for r in recs
    ]
    nxt = _encode_cursor(recs[-1]) if more and recs else None
    if nxt:
        response.headers["Link"] = f'</v1/jobs?limit={limit}&cursor={nxt}>; rel="next"'
    return JobList(data=page, next_cursor=nxt)


def _owned(state: AppState, job_id: str, owner: str) -> JobRecord:
    rec = state.store.get_owned(job_id, owner)
    if rec is None:
        raise ProblemError("job-not-found", "no such job (or it expired, or it is not yours)")
    return rec  # a read never writes: jobs of dead workers are recovered by the workers' reaper


@router.get(
    "/jobs/{job_id}",
    response_model=JobPublic,
    summary="Job status, progress and links",
    responses=problem_responses(401, 404),
)
def get_job(state: StateDep, owner: OwnerDep, job_id: JobId) -> JSONResponse:
    """Status (queued, running, succeeded, failed, canceled), progress, timestamps, error and links."""
    return _job_response(state, _owned(state, job_id, owner))


@router.delete(
    "/jobs/{job_id}",
    summary="Cancel a job, or delete a finished one",
    responses={
        202: {
            "model": JobPublic,
            "description": "Cancel accepted (queued jobs are canceled at once, running ones between stages)",
        },
        204: {"description": "Finished job and its artifacts deleted"},
        **problem_responses(401, 404),
    },
    status_code=202,
    response_model=JobPublic,
)
def delete_job(state: StateDep, owner: OwnerDep, job_id: JobId) -> Response:
    """Cancel a queued/running job (cooperative, between stages) or delete a finished one's artifacts."""
    rec = _owned(state, job_id, owner)
    if rec.status in FINISHED:
        state.store.delete(job_id, owner)
        state.results.remove(job_id)
        logger.info("job %s deleted", job_id)
        return Response(status_code=204)
    if rec.status == "queued":
        if state.store.transition(job_id, "canceled", ("queued",), finished_at=time.time(), stage="canceled"):
            lifecycle.cancel_queued_rq(state.raw, state.settings, rec)
            state.store.set_ttl(job_id, state.settings.result_ttl_s)
            logger.info("job %s canceled while queued", job_id)
            return _job_response(state, _owned(state, job_id, owner), 202)
        rec = _owned(state, job_id, owner)  # it started meanwhile
    if rec.status == "running":
        state.store.request_cancel(job_id)
        logger.info("job %s: cancel requested while running", job_id)
    return _job_response(state, _owned(state, job_id, owner), 202)


def _finished_artifact(state: AppState, owner: str, job_id: str) -> JobRecord:
    rec = _owned(state, job_id, owner)
    if rec.status != "succeeded":
        raise ProblemError(
            "job-not-finished",
            f"the job is {rec.status}; artifacts exist once it succeeded",
            status_now=rec.status,
        )
    return rec


_CACHE = {"Cache-Control": "private, max-age=3600"}


def _artifact_response(
    state: AppState,
    owner: str,
    job_id: str,
    name: str,
    media_type: str,
    filename: str | None = None,
) -> FileResponse:
    """A finished job's artifact `name` as a cached file response (404 problem when it has none)."""
    _finished_artifact(state, owner, job_id)
    path = state.results.artifact(job_id, name)
    if path is None:
        optional = "" if name == "result.json" else " (not in options.outputs)"
        raise ProblemError("artifact-not-found", f"this job produced no {name}{optional}")
    return FileResponse(path, media_type=media_type, filename=filename, headers=_CACHE)


@router.get(
    "/jobs/{job_id}/result",
    summary="JSON summary of a finished job",
    responses={
        200: {
            "content": {"application/json": {}},
            "description": ("poses (T_1_from_k), intrinsics used, planes, counts, timings, model id"),
        },
        **problem_responses(401, 404, 409),
    },
)
def get_result(state: StateDep, owner: OwnerDep, job_id: JobId) -> FileResponse:
    """The result summary (`result.json`)."""
    return _artifact_response(state, owner, job_id, "result.json", "application/json")


@router.get(
    "/jobs/{job_id}/scene.glb",
    summary="The scene as GLB",
    responses={
        200: {"content": {"model/gltf-binary": {}}, "description": "binary glTF, metres"},
        **problem_responses(401, 404, 409),
    },
)
def get_scene(state: StateDep, owner: OwnerDep, job_id: JobId) -> FileResponse:
    """One mesh node per plane instance plus camera frusta (glTF axes, metric)."""
    return _artifact_response(state, owner, job_id, "scene.glb", "model/gltf-binary")


@router.get(
    "/jobs/{job_id}/scene_textured.glb",
    summary="The scene as GLB, planes textured from the images",
    responses={
        200: {"content": {"model/gltf-binary": {}}, "description": "binary glTF, metres"},
        **problem_responses(401, 404, 409),
    },
)
def get_scene_textured(state: StateDep, owner: OwnerDep, job_id: JobId) -> FileResponse:
    """Like scene.glb, with image textures (only when "glb_textured" is in options.outputs)."""
    return _artifact_response(state, owner, job_id, "scene_textured.glb", "model/gltf-binary")


@router.get(
    "/jobs/{job_id}/primitives.ply",
    summary="Raw primitives as PLY",
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "PLY mesh"},
        **problem_responses(401, 404, 409),
    },
)
def get_primitives(state: StateDep, owner: OwnerDep, job_id: JobId) -> FileResponse:
    """The selected primitives, two triangles each, in view 1's camera frame."""
    return _artifact_response(
        state,
        owner,
        job_id,
        "primitives.ply",
        "application/octet-stream",
        filename=f"{job_id}-primitives.ply",
    )


# The exports for other tools (docs/api.md, "Exports"): file name -> (summary, description); the media types
# are the manifest's (plana3r_core.manifest.ARTIFACT_FILES).  Each is downloaded as "{job id}-{name}".
_EXPORTS = {
    "colmap.zip": (
        "COLMAP sparse model",
        "zip: sparse/0/ (COLMAP binary and text: PINHOLE cameras, world-to-camera poses in metres, "
        "points3D from the matches) and images/view_NN.jpg",
    ),
    "nerfstudio.zip": (
        "nerfstudio dataset",
        "zip: transforms.json (camera-to-world, OpenGL camera axes, +Z up), images/view_NN.jpg, "
        "pointcloud.ply",
    ),
    "pointcloud.ply": (
        "Coloured point cloud of the depth maps",
        "binary PLY: x y z (camera 1 OpenCV frame, metres), red green blue, plane_id, view, u v",
    ),
    "scene.usdz": (
        "The planes as USDZ (AR Quick Look)",
        "USDZ package: metres, Y-up; textured from the photos when glb_textured was asked for",
    ),
    "layout.json": (
        "The floor plan as JSON (floorplan)",
        "walls (segments on the floor plane with length, height, plane ids), corners, the floor polygons and "
        "area, the cameras; gravity frame, metres; layout_warning says what is missing",
    ),
    "floorplan.svg": (
        "The floor plan as SVG (floorplan)",
        "the plan seen from above: walls with their lengths, the floor seen, cameras, a scale bar",
    ),
    "floorplan.dxf": (
        "The floor plan as DXF (floorplan)",
        "DXF R2010 (ezdxf), metres ($INSUNITS 6): walls as LWPOLYLINEs on layer WALLS, DIMENSION entities",
    ),
}


def _export_route(name: str, summary: str, description: str) -> None:
    media_type = ARTIFACT_FILES[name]

    def get_export(state: StateDep, owner: OwnerDep, job_id: JobId) -> FileResponse:
        return _artifact_response(state, owner, job_id, name, media_type, filename=f"{job_id}-{name}")

    get_export.__doc__ = f"{summary} (only when its output is in options.outputs)."
    router.add_api_route(
        f"/jobs/{{job_id}}/{name}", get_export, methods=["GET"], summary=summary,
        name=f"get_{name.replace('.', '_')}",
        responses={
            200: {"content": {media_type: {}}, "description": description}, **problem_responses(401, 404, 409)
        },
    )  # fmt: skip


for _name, (_summary, _description) in _EXPORTS.items():
    _export_route(_name, _summary, _description)


ViewFile = StrEnum("ViewFile", {name: f"{name}.png" for name in VIEW_NAMES})  # the manifest's view images


@router.get(
    "/jobs/{job_id}/views/{k}/{name}",
    summary="Per-view image",
    responses={
        200: {
            "content": {"image/png": {}},
            "description": (
                "segmentation: colour overlay; labels: uint16 plane ids (0 = none); depth: uint16 mm "
                "(0 = invalid); normal: RGB-encoded camera-frame normals"
            ),
        },
        **problem_responses(401, 404, 409),
    },
)
def get_view(
    state: StateDep,
    owner: OwnerDep,
    job_id: JobId,
    k: Annotated[int, Path(ge=0, le=63, description="view index, from 0")],
    name: ViewFile,
) -> FileResponse:
    """One per-view PNG."""
    rec = _finished_artifact(state, owner, job_id)
    if k >= rec.n_images:
        raise ProblemError("artifact-not-found", f"the job has {rec.n_images} views (0..{rec.n_images - 1})")
    path = state.results.view_artifact(job_id, k, name.value.removesuffix(".png"))
    if path is None:
        raise ProblemError("artifact-not-found", f"this job produced no views/{k}/{name.value}")
    return FileResponse(path, media_type="image/png", headers=_CACHE)


@router.get(
    "/models", response_model=ModelList, summary="Models this server runs", responses=problem_responses(401)
)
def list_models(state: StateDep, owner: OwnerDep) -> ModelList:
    """The model names `options.model` accepts, and whether each predicts its field of view."""
    s = state.settings
    return ModelList(
        data=[ModelInfo(name=m, predicts_fov=predicts_fov(m)) for m in s.models], auth=s.auth_enabled
    )
