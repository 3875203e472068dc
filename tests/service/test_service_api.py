"""The API against a real Redis (no worker): submission, validation corpus, auth, idempotency, listing,
cancel, health, metrics and the OpenAPI document."""

from __future__ import annotations

import io
import json
import struct
import time
import zlib
from pathlib import Path

import pytest
from conftest import AUTH_A, AUTH_B, make_settings
from fastapi.testclient import TestClient
from PIL import Image
from svc_helpers import exif_photo, intr, jpeg_bytes, jpeg_scan_start, photo_jpeg, png_bytes

from jobs.store import JobStore
from service.app import create_app

PROBLEM = "application/problem+json"


def files_of(*blobs: bytes, ctype: str = "image/png", name: str = "x.png"):
    return [("images", (f"{k}-{name}", b, ctype)) for k, b in enumerate(blobs)]


def submit(client, blobs=None, intrinsics=None, headers=AUTH_A, options=None, **kw):
    blobs = blobs if blobs is not None else [png_bytes(), png_bytes()]
    data = {"intrinsics": json.dumps(intr() if intrinsics is None else intrinsics)}
    if options is not None:
        data["options"] = json.dumps(options)
    return client.post("/v1/jobs", files=files_of(*blobs), data=data, headers=headers, **kw)


def queued(rconn) -> int:
    return int(rconn.llen("rq:queue:plana3r-tiny"))


def job_dirs(data_dir) -> set[str]:
    d = data_dir / "jobs"
    return {p.name for p in d.iterdir()} if d.exists() else set()


def test_submit_returns_202_location_and_queues(client, rconn, data_dir):
    r = submit(client)
    assert r.status_code == 202, r.text
    body = r.json()
    assert r.headers["location"] == f"/v1/jobs/{body['id']}"
    assert body["status"] == "queued" and body["n_images"] == 2 and body["model"] == "tiny"
    assert len(body["id"]) >= 22
    assert queued(rconn) == 1
    inputs = data_dir / "jobs" / body["id"] / "inputs"
    assert sorted(p.name for p in inputs.iterdir()) == ["0.png", "1.png", "request.json"]
    req = json.loads((inputs / "request.json").read_text())
    assert req["intrinsics"] == [intr(), intr()]
    got = client.get(r.headers["location"], headers=AUTH_A)
    assert got.status_code == 200 and got.json()["status"] == "queued"


def test_one_intrinsics_per_image_and_jpeg(client):
    ks = [intr(64, 48), {"fx": 50.0, "fy": 51.0, "cx": 30.0, "cy": 20.0}, intr(64, 48)]
    r = submit(client, [jpeg_bytes(), png_bytes(), jpeg_bytes()], intrinsics=ks)
    assert r.status_code == 202, r.text
    assert r.json()["n_images"] == 3


def _stored_request(data_dir, job_id: str) -> dict:
    return json.loads((data_dir / "jobs" / job_id / "inputs" / "request.json").read_text())


def test_intrinsics_are_optional_for_every_model(redis_srv, rconn, data_dir):
    """Every model the app serves (here all registered ones: plana3r-v1 and tiny without a FoV head,
    plana3r-v2 with one) takes a job without intrinsics (or with null for a view): the worker finds K (EXIF,
    else the prior, or the model's FoV)."""
    from plana3r_core.model.configs import list_models

    models = list_models()
    assert {"tiny", "plana3r-v1", "plana3r-v2"} <= set(models)
    rconn.flushdb()
    with TestClient(create_app(make_settings(redis_srv, data_dir, models=models))) as client:
        served = [m["name"] for m in client.get("/v1/models", headers=AUTH_A).json()["data"]]
        assert sorted(served) == sorted(models)
        for m in served:
            opts = json.dumps({"model": m})
            r = client.post("/v1/jobs", files=files_of(png_bytes(), png_bytes()), data={"options": opts},
                            headers=AUTH_A)  # fmt: skip
            assert r.status_code == 202, (m, r.text)
            assert r.json()["model"] == m and _stored_request(data_dir, r.json()["id"])["intrinsics"] is None
            r = submit(client, intrinsics=[intr(), None], options={"model": m})
            assert r.status_code == 202, (m, r.text)
            assert _stored_request(data_dir, r.json()["id"])["intrinsics"] == [intr(), None]


def test_sizes_and_intrinsics_refer_to_the_upright_image(client, data_dir):
    """A 64 x 48 JPEG with EXIF orientation 6 is a 48 x 64 portrait photo: its K is checked against that."""
    import numpy as np

    stored = np.zeros((48, 64, 3), np.uint8)
    portrait = {"fx": 40.0, "fy": 40.0, "cx": 23.5, "cy": 55.0}  # cy inside 64 rows, outside 48
    blobs = [exif_photo(stored, orientation=6), exif_photo(stored, orientation=6)]
    r = submit(client, blobs, intrinsics=portrait)
    assert r.status_code == 202, r.text
    assert _stored_request(data_dir, r.json()["id"])["sizes"] == [[48, 64], [48, 64]]
    r = submit(client, [exif_photo(stored, orientation=1)] * 2, intrinsics=portrait)
    assert r.status_code == 422 and "outside the 64x48 image" in r.json()["detail"], r.text


def test_heic_is_accepted(client, data_dir):
    r = client.post(
        "/v1/jobs", files=files_of(_heic(), _heic(), ctype="image/heic", name="x.heic"), headers=AUTH_A
    )
    assert r.status_code == 202, r.text
    inputs = data_dir / "jobs" / r.json()["id"] / "inputs"
    assert sorted(p.name for p in inputs.iterdir()) == ["0.heic", "1.heic", "request.json"]
    assert _stored_request(data_dir, r.json()["id"])["sizes"] == [[128, 96], [128, 96]]


def _png_header_only(w: int, h: int) -> bytes:
    def chunk(t: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b"\x00" * 64))
        + chunk(b"IEND", b"")
    )


def _one_by_one() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (1, 1)).save(buf, format="PNG")
    return buf.getvalue()


def _corrupt_mid_scan(data: bytes) -> bytes:
    """A marker that is not allowed inside entropy-coded data, halfway through the scan."""
    mid = (jpeg_scan_start(data) + len(data)) // 2
    return data[:mid] + b"\xff\xc4" + data[mid:]


GOOD = png_bytes()
PHOTO = photo_jpeg()


def _heic(damage: bool = False) -> bytes:
    """A real HEIC (pillow-heif) of a photo-like picture; `damage`: its coded data overwritten."""
    import numpy as np

    rng = np.random.default_rng(1)
    data = exif_photo((rng.random((96, 128, 3)) * 255).astype(np.uint8), fmt="HEIF")
    if damage:
        mdat = data.index(b"mdat") + 4
        data = data[:mdat] + bytes(len(data) - mdat)
    return data


BAD_CASES = {
    "zero bytes": dict(blobs=[b"", GOOD], status=422, kind="invalid-image"),
    "truncated jpeg": dict(blobs=[jpeg_bytes(256, 192)[:300], GOOD], status=422, kind="invalid-image"),
    "half a jpeg": dict(blobs=[jpeg_bytes(256, 192)[:600], GOOD], status=422, kind="invalid-image"),
    "jpeg cut before EOI": dict(blobs=[PHOTO[:-2], GOOD], status=422, kind="invalid-image"),
    "jpeg corrupted mid-scan": dict(blobs=[_corrupt_mid_scan(PHOTO), GOOD], status=422, kind="invalid-image"),
    "text named png": dict(
        blobs=[b"hello, I am not an image\n" * 10, GOOD], status=415, kind="unsupported-media-type"
    ),
    "1x1 image": dict(blobs=[_one_by_one(), GOOD], status=422, kind="invalid-image"),
    "30000x30000 header": dict(
        blobs=[_png_header_only(30000, 30000), GOOD], status=413, kind="image-too-large"
    ),
    "3 images 2 intrinsics": dict(
        blobs=[GOOD, GOOD, GOOD], intrinsics=[intr(), intr()], status=422, kind="invalid-intrinsics"
    ),
    "nan focal": dict(
        intrinsics_raw='{"fx": NaN, "fy": 10, "cx": 30, "cy": 20}', status=422, kind="invalid-intrinsics"
    ),
    "negative focal": dict(
        intrinsics={"fx": -50.0, "fy": 50.0, "cx": 30.0, "cy": 20.0}, status=422, kind="invalid-intrinsics"
    ),
    "principal point outside": dict(
        intrinsics={"fx": 50.0, "fy": 50.0, "cx": 300.0, "cy": 20.0}, status=422, kind="invalid-intrinsics"
    ),
    "17 images": dict(blobs=[GOOD] * 17, status=422, kind="invalid-image-count"),
    "intrinsics not json": dict(intrinsics_raw="fx=1", status=422, kind="invalid-intrinsics"),
    "intrinsics list of numbers": dict(intrinsics_raw="[1, 2]", status=422, kind="invalid-intrinsics"),
    "heic truncated": dict(blobs=[_heic()[:600], GOOD], status=422, kind="invalid-image"),
    "heic damaged after its header": dict(blobs=[_heic(damage=True), GOOD], status=422, kind="invalid-image"),
    "heic header only": dict(blobs=[_heic()[:40], GOOD], status=422, kind="invalid-image"),
    "unknown option": dict(options={"nope": 1}, status=422, kind="invalid-options"),
    "unknown model": dict(options={"model": "huge"}, status=422, kind="invalid-options"),
    "gif": dict(blobs=[None, GOOD], status=415, kind="unsupported-media-type"),
}


def _gif() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (64, 48)).save(buf, format="GIF")
    return buf.getvalue()


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_bad_input_corpus_is_4xx_problem_and_nothing_enqueued(client, rconn, data_dir, case):
    spec = dict(BAD_CASES[case])
    status, kind = spec.pop("status"), spec.pop("kind")
    blobs = [(_gif() if b is None else b) for b in spec.pop("blobs", [GOOD, GOOD])]
    before_dirs = job_dirs(data_dir)
    data = {}
    if "intrinsics_raw" in spec:
        data["intrinsics"] = spec.pop("intrinsics_raw")
    else:
        data["intrinsics"] = json.dumps(spec.pop("intrinsics", intr()))
    if "options" in spec:
        data["options"] = json.dumps(spec.pop("options"))
    r = client.post("/v1/jobs", files=files_of(*blobs), data=data, headers=AUTH_A)
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["type"].endswith("/" + kind) and body["status"] == status and body["detail"]
    assert "Traceback" not in r.text and "/work" not in r.text
    assert queued(rconn) == 0
    assert job_dirs(data_dir) == before_dirs
    assert rconn.zcard("plana3r:expiry") == 0


def test_oversize_upload_is_413_without_reading_it(redis_srv, data_dir, rconn):
    rconn.flushdb()
    s = make_settings(redis_srv, data_dir, max_image_bytes=50_000, max_images=2)
    with TestClient(create_app(s)) as c:
        big = png_bytes(64, 48) + b"\0" * 60_000  # too many bytes for one image, but under the request cap
        r = c.post(
            "/v1/jobs", files=files_of(big, GOOD), data={"intrinsics": json.dumps(intr())}, headers=AUTH_A
        )
        assert r.status_code == 413 and r.json()["type"].endswith("/payload-too-large")
        assert r.json()["detail"] == "image 0 is larger than 50000 bytes"  # not "(0, 50000)"
        assert r.json()["limit"] == 50000 and r.json()["index"] == 0
        huge = b"\0" * (s.max_request_bytes + 10)  # over the whole-request cap: refused from Content-Length
        r = c.post(
            "/v1/jobs", files=files_of(huge, GOOD), data={"intrinsics": json.dumps(intr())}, headers=AUTH_A
        )
        assert r.status_code == 413 and r.headers["content-type"].startswith(PROBLEM)

        def chunks():
            yield b'--x\r\nContent-Disposition: form-data; name="images"; filename="a.png"\r\n\r\n'
            for _ in range(200):
                yield b"\0" * 10_000

        r = c.post(
            "/v1/jobs",
            content=chunks(),
            headers={**AUTH_A, "Content-Type": "multipart/form-data; boundary=x"},
        )
        assert r.status_code == 413, r.text
    assert queued(rconn) == 0


def test_wrong_content_types(client, rconn):
    r = client.post("/v1/jobs", json={"images": []}, headers=AUTH_A)
    assert r.status_code == 415 and r.headers["content-type"].startswith(PROBLEM)
    r = client.post(
        "/v1/jobs",
        files=files_of(GOOD, GOOD, ctype="text/plain"),
        data={"intrinsics": json.dumps(intr())},
        headers=AUTH_A,
    )
    assert r.status_code == 415 and r.json()["type"].endswith("/unsupported-media-type")
    assert queued(rconn) == 0


def test_auth_required_and_isolated(client):
    assert submit(client, headers={}).status_code == 401
    r = submit(client, headers={"Authorization": "Bearer not-a-key-0123456789"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert r.headers["content-type"].startswith(PROBLEM)
    job = submit(client).json()
    for path in ("", "/result", "/scene.glb", "/primitives.ply", "/views/0/depth.png"):
        rb = client.get(f"/v1/jobs/{job['id']}{path}", headers=AUTH_B)
        assert rb.status_code == 404, (path, rb.text)
        assert rb.json()["type"].endswith("/job-not-found")
    assert client.delete(f"/v1/jobs/{job['id']}", headers=AUTH_B).status_code == 404
    assert client.get("/v1/jobs", headers=AUTH_B).json()["data"] == []
    assert [j["id"] for j in client.get("/v1/jobs", headers=AUTH_A).json()["data"]] == [job["id"]]
    assert client.get(f"/v1/jobs/{job['id']}", headers=AUTH_A).status_code == 200


def test_idempotency(client, rconn):
    h = {**AUTH_A, "Idempotency-Key": "abc-123"}
    first = submit(client, headers=h)
    assert first.status_code == 202
    again = submit(client, headers=h)
    assert again.status_code == 200 and again.json()["id"] == first.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    assert queued(rconn) == 1
    other = submit(client, blobs=[png_bytes(color=(1, 2, 3)), png_bytes()], headers=h)
    assert other.status_code == 422 and other.json()["type"].endswith("/idempotency-key-reused")
    # the same key under another API key is another namespace
    b = submit(client, headers={**AUTH_B, "Idempotency-Key": "abc-123"})
    assert b.status_code == 202 and b.json()["id"] != first.json()["id"]
    assert queued(rconn) == 2


def test_list_pagination_newest_first(client):
    ids = [submit(client).json()["id"] for _ in range(5)]
    seen, cursor = [], None
    while True:
        params = {"limit": 2} | ({"cursor": cursor} if cursor else {})
        r = client.get("/v1/jobs", params=params, headers=AUTH_A)
        assert r.status_code == 200
        page = r.json()
        seen += [j["id"] for j in page["data"]]
        cursor = page["next_cursor"]
        if not cursor:
            break
        assert 'rel="next"' in r.headers["link"]
    assert seen == ids[::-1]
    assert client.get("/v1/jobs", params={"cursor": "!!!"}, headers=AUTH_A).status_code == 422


def test_cancel_queued_then_delete(client, rconn, data_dir):
    job = submit(client).json()
    r = client.delete(f"/v1/jobs/{job['id']}", headers=AUTH_A)
    assert r.status_code == 202 and r.json()["status"] == "canceled"
    assert queued(rconn) == 0
    r = client.get(f"/v1/jobs/{job['id']}/result", headers=AUTH_A)
    assert r.status_code == 409 and r.json()["type"].endswith("/job-not-finished")
    assert client.delete(f"/v1/jobs/{job['id']}", headers=AUTH_A).status_code == 204
    assert client.get(f"/v1/jobs/{job['id']}", headers=AUTH_A).status_code == 404
    assert not (data_dir / "jobs" / job["id"]).exists()


def test_queue_full_is_503_with_retry_after(redis_srv, data_dir, rconn):
    rconn.flushdb()
    s = make_settings(redis_srv, data_dir, max_queue_length=2, retry_after_s=7)
    with TestClient(create_app(s)) as c:
        assert submit(c).status_code == 202
        assert submit(c).status_code == 202
        r = submit(c)
        assert r.status_code == 503 and r.headers["retry-after"] == "7"
        assert r.json()["type"].endswith("/queue-full")
    assert queued(rconn) == 2


def test_rate_limit_is_429(redis_srv, data_dir, rconn):
    rconn.flushdb()
    s = make_settings(redis_srv, data_dir, rate_limit_per_minute=3)
    with TestClient(create_app(s)) as c:
        codes = [submit(c).status_code for _ in range(4)]
        assert codes[:3] == [202] * 3 and codes[3] == 429
        assert submit(c, headers=AUTH_B).status_code == 202  # per key


def test_readiness_per_model(redis_srv, data_dir, rconn):
    """/readyz counts live workers (extension loaded) per accepted model and names a model without one."""
    rconn.flushdb()
    settings = make_settings(redis_srv, data_dir, models="tiny,plana3r-v2")
    store = JobStore(rconn, settings.queue_prefix)
    with TestClient(create_app(settings)) as c:
        store.heartbeat("w1", {"name": "w1", "model": "tiny", "ready": True, "ext_loaded": True}, ttl_s=30)
        store.heartbeat("w2", {"name": "w2", "model": "tiny", "ready": True, "ext_loaded": True}, ttl_s=30)
        store.heartbeat("w3", {"name": "w3", "model": "plana3r-v2", "ready": False}, ttl_s=30)
        r = c.get("/readyz")
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["workers"] == 2 and body["models"] == {"tiny": 2, "plana3r-v2": 0}
        assert body["detail"] == "no live worker for model plana3r-v2"
        store.heartbeat(
            "w4", {"name": "w4", "model": "plana3r-v2", "ready": True, "ext_loaded": True}, ttl_s=30
        )
        body = c.get("/readyz").json()
        assert body["models"] == {"tiny": 2, "plana3r-v2": 1} and body["detail"] is None
        store.heartbeat(
            "w5",
            {"name": "w5", "model": "tiny", "ready": True, "backend": "simulated", "precision": "int8"},
            ttl_s=30,
        )
        body = c.get("/readyz").json()
        assert body["backends"] == {"simulated": 1, "unknown": 3} and body["ext_loaded"] == 3
        assert body["precisions"] == {"int8": 1, "unknown": 3}
    rconn.flushdb()


def test_unknown_job_and_bad_ids(client):
    r = client.get("/v1/jobs/" + "A" * 24, headers=AUTH_A)
    assert r.status_code == 404 and r.json()["type"].endswith("/job-not-found")
    for bad in ("..%2F..%2Fetc", "short", "a" * 65):
        r = client.get(f"/v1/jobs/{bad}", headers=AUTH_A)
        assert r.status_code in (404, 422) and r.headers["content-type"].startswith(PROBLEM)


def test_health_ready_metrics_openapi(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    r = client.get("/readyz")
    assert r.status_code == 503 and r.json()["redis"] is True and r.json()["workers"] == 0
    assert r.json()["models"] == {"tiny": 0}
    submit(client)
    m = client.get("/metrics")
    assert m.status_code == 200
    assert 'plana3r_http_requests_total{method="POST",route="/v1/jobs",status="202"}' in m.text
    assert 'plana3r_queue_depth{queue="plana3r-tiny"} 1.0' in m.text
    spec = client.get("/openapi.json").json()
    post = spec["paths"]["/v1/jobs"]["post"]
    assert "multipart/form-data" in post["requestBody"]["content"]
    for code in ("202", "401", "413", "415", "422", "429", "503"):
        assert code in post["responses"], code
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            assert op.get("responses"), (method, path)
            if path.startswith("/v1/"):
                assert "401" in op["responses"], (method, path)
    assert "Problem" in spec["components"]["schemas"]


def test_auth_off_only_on_loopback(redis_srv, data_dir):
    s = make_settings(redis_srv, data_dir, api_keys="", bind_host="0.0.0.0")
    with pytest.raises(ValueError, match="loopback"):
        create_app(s)
    s = make_settings(redis_srv, data_dir, api_keys="", bind_host="127.0.0.1")
    with TestClient(create_app(s)) as c:
        assert submit(c, headers={}).status_code == 202


def test_cleaner_removes_expired_artifacts_only(client, rconn, data_dir, settings):
    from jobs.lifecycle import clean_expired
    from jobs.results import ResultStore
    from jobs.store import JobStore

    store, results = JobStore(rconn), ResultStore(data_dir)
    old, fresh = submit(client).json()["id"], submit(client).json()["id"]
    store.transition(old, "succeeded", ("queued",), finished_at=1.0)
    rconn.zadd(store.expiry_key, {old: 1.0})  # expired long ago
    assert clean_expired(store, results) == 1
    assert not (data_dir / "jobs" / old).exists() and (data_dir / "jobs" / fresh).exists()
    rconn.zadd(store.expiry_key, {fresh: 1.0})  # expired but still queued: kept
    assert clean_expired(store, results) == 0 and (data_dir / "jobs" / fresh).exists()


def test_every_artifact_of_the_manifest_has_its_link():
    """A succeeded job links each whole-job artifact it has (jobs.manifest.ARTIFACT_LINKS), nothing else."""
    from jobs.manifest import ARTIFACT_FILES, ARTIFACT_LINKS
    from jobs.store import JobRecord
    from service.schemas import JobLinks, JobPublic

    assert set(ARTIFACT_LINKS) == set(ARTIFACT_FILES)
    assert {f for f, _ in ARTIFACT_LINKS.values()} | {"self", "views"} == set(JobLinks.model_fields)
    rec = JobRecord(
        id="j1", owner="o", status="succeeded", created_at=1.0, model="tiny", n_images=2, options={}
    )
    links = JobPublic.from_record(rec, ["result.json", "scene.glb", "views/1/labels.png"]).links
    assert (links.result, links.scene_glb) == ("/v1/jobs/j1/result", "/v1/jobs/j1/scene.glb")
    assert links.scene_textured_glb is None and links.primitives_ply is None
    assert [v.labels for v in links.views] == ["/v1/jobs/j1/views/1/labels.png"]


def test_the_page_has_words_for_every_job_stage():
    """The page shows each progress stage in words (STAGE_WORDS in app.js); the stages themselves are the
    manifest's, so a stage added to the pipeline needs its words here, or the page shows its raw name."""
    import re

    from jobs.manifest import JOB_STAGES

    app_js = (Path(__file__).resolve().parents[2] / "service" / "static" / "app.js").read_text()
    block = re.search(r"const STAGE_WORDS = \{(.*?)\};", app_js, re.S)
    assert block is not None
    words = dict(re.findall(r"^\s*(\w+): '([^']+)',$", block.group(1), re.M))
    assert set(JOB_STAGES) | {"queued", "done"} == set(words), sorted(words)


def test_web_page_and_static_files_are_served_without_auth(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "<html" in r.text.lower()
    assert client.get("/static/app.js").status_code == 200
    assert client.get("/static/../settings.py").status_code == 404
    models = client.get("/v1/models", headers=AUTH_A).json()
    assert models == {"data": [{"name": "tiny", "predicts_fov": False}], "auth": True}


def test_running_job_whose_live_worker_moved_on_is_reaped(redis_srv, data_dir, rconn):
    """The worker-side reaper re-queues a job whose live worker moved on; GET only reads."""
    import redis as redis_mod

    from worker.reaper import reap_abandoned

    rconn.flushdb()
    while rconn.info("server")["uptime_in_seconds"] < 2:  # the reaper waits 2 x worker_ttl after a restart
        time.sleep(0.2)
    settings = make_settings(redis_srv, data_dir, worker_ttl_s=0.5, reaper_interval_s=0.01)
    client = TestClient(create_app(settings))
    store = JobStore(rconn)
    raw = redis_mod.Redis.from_url(redis_srv.url)
    job = submit(client).json()["id"]
    store.heartbeat("w-alive", {"name": "w-alive", "current_job": "", "ready": True}, 30)
    rconn.delete("rq:queue:plana3r-tiny")  # nobody will run it again: the retry stays queued
    store.transition(job, "running", ("queued",), worker="w-alive", attempts=1, started_at=1.0)
    store.mark_running(job)
    assert client.get(f"/v1/jobs/{job}", headers=AUTH_A).json()["status"] == "running"  # a read: no write
    assert rconn.llen("rq:queue:plana3r-tiny") == 0
    assert reap_abandoned(store, raw, settings) == 1
    body = client.get(f"/v1/jobs/{job}", headers=AUTH_A).json()
    assert body["status"] == "queued" and body["attempts"] == 1  # re-queued once (abandoned_retries=1)
    assert rconn.llen("rq:queue:plana3r-tiny") == 1
    store.heartbeat("w-alive", {"current_job": job}, 30)  # a worker that is running it is left alone
    store.transition(job, "running", ("queued",), worker="w-alive", attempts=2, started_at=1.0)
    store.mark_running(job)
    time.sleep(0.02)  # the reaper's lock (reaper_interval_s) has expired
    assert reap_abandoned(store, raw, settings) == 0
    assert client.get(f"/v1/jobs/{job}", headers=AUTH_A).json()["status"] == "running"
    raw.close()


def test_reading_a_job_of_a_dead_worker_writes_nothing(redis_srv, data_dir, rconn):
    """GET /v1/jobs/{id} of a running job whose worker is gone changes neither the record nor the queue."""
    rconn.flushdb()
    while rconn.info("server")["uptime_in_seconds"] < 2:
        time.sleep(0.2)
    client = TestClient(create_app(make_settings(redis_srv, data_dir, worker_ttl_s=0.5)))
    store = JobStore(rconn)
    job = submit(client).json()["id"]
    rconn.delete("rq:queue:plana3r-tiny")
    store.transition(job, "running", ("queued",), worker="w-dead", attempts=1, started_at=1.0)
    before = rconn.hgetall(store.job_key(job))
    for _ in range(3):
        assert client.get(f"/v1/jobs/{job}", headers=AUTH_A).json()["status"] == "running"
    assert rconn.hgetall(store.job_key(job)) == before
    assert rconn.llen("rq:queue:plana3r-tiny") == 0


def test_single_image_is_accepted(client):
    """1-16 images: one image is run by the pipeline as the pair (image, image)."""
    r = submit(client, blobs=[png_bytes()])
    assert r.status_code == 202, r.text
    assert r.json()["n_images"] == 1


@pytest.mark.parametrize(
    ("k", "why"),
    [
        (
            {"fx": 1e300, "fy": 50.0, "cx": 31.5, "cy": 23.5},
            "fx = 1e+300 px is outside 0.05..50 x the image width",
        ),
        ({"fx": 1e-300, "fy": 50.0, "cx": 31.5, "cy": 23.5}, "fx = 1e-300 px is outside"),
        ({"fx": 50.0, "fy": 3201.0, "cx": 31.5, "cy": 23.5}, "fy = 3201 px is outside"),
        ({"fx": 3.1, "fy": 50.0, "cx": 31.5, "cy": 23.5}, "(3.2..3200 px for a 64 px wide image)"),
    ],
)
def test_intrinsics_that_cannot_run_are_422_in_the_api(client, rconn, k, why):
    r = submit(client, intrinsics=k)
    assert r.status_code == 422 and r.json()["type"].endswith("/invalid-intrinsics"), r.text
    detail = r.json()["detail"]
    assert why in detail and "_" not in detail and "(" not in detail.split("width")[0]  # no internal names
    assert queued(rconn) == 0


def test_queue_limit_holds_under_concurrent_submissions(redis_srv, data_dir, rconn):
    """The queue-length check and the enqueue are one transaction: 40 racing submissions, limit 5."""
    from concurrent.futures import ThreadPoolExecutor

    rconn.flushdb()
    s = make_settings(redis_srv, data_dir, max_queue_length=5)
    before = set((data_dir / "jobs").iterdir()) if (data_dir / "jobs").exists() else set()
    with TestClient(create_app(s)) as c, ThreadPoolExecutor(16) as pool:
        codes = list(pool.map(lambda _: submit(c).status_code, range(40)))
    assert codes.count(202) == 5 and codes.count(503) == 35, codes
    assert queued(rconn) == 5
    assert len(set((data_dir / "jobs").iterdir()) - before) == 5  # refused uploads left no folder behind
    assert len(rconn.keys("plana3r:job:*")) == 5


def test_too_elongated_image_is_422_before_queueing(client, rconn):
    """32x1000 passes the size checks but crops to nothing at the network's resolution."""
    r = submit(client, blobs=[png_bytes(1000, 32), png_bytes(1000, 32)], intrinsics=intr(1000, 32))
    assert r.status_code == 422 and r.json()["type"].endswith("/invalid-image"), r.text
    assert "too small or too elongated" in r.json()["detail"]
    assert queued(rconn) == 0
