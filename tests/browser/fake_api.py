"""A tiny stand-in for the Plana3R API (ARCHITECTURE.md section 4): page tests without model or Redis.

It serves `service/static/` exactly as the real app lays it out (`/` = index.html, `/static/...`), checks the
bearer key when one is configured, accepts multipart uploads (decoding every image with Pillow, answering
problem+json for a bad one), walks a job through the pipeline stages, and serves a real GLB (coloured planes
in glTF axes), segmentation PNGs and a result JSON shaped like the real one.
"""

from __future__ import annotations

import io
import json
import math
import mimetypes
import secrets
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from email.parser import BytesParser
from email.policy import default as default_policy
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from PIL import Image

from jobs.manifest import ARTIFACT_LINKS, JOB_STAGES, VIEW_NAMES
from plana3r_core.inputs.photo import open_image, upright_size

STATIC = Path(__file__).resolve().parents[2] / "service" / "static"
PLANE_COLOURS = [(230, 80, 60), (60, 160, 230), (90, 200, 90), (240, 200, 60)]


@dataclass
class FakeJob:
    id: str
    created_at: float
    n_images: int
    sizes: list[tuple[int, int]]
    intrinsics: Any
    options: dict[str, Any]
    polls: int = 0
    status: str = "queued"
    artifacts: dict[str, bytes] = field(default_factory=dict)


def _rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def scene_glb(textured: bool = False) -> bytes:
    """Four coloured quads (floor, back wall, side wall, table) in glTF axes, metres, one node each."""
    scene = trimesh.Scene()
    quads = [
        ("plane_1_floor", [[-1.5, -1.2, -0.5], [1.5, -1.2, -0.5], [1.5, -1.2, -4.0], [-1.5, -1.2, -4.0]]),
        ("plane_2_wall", [[-1.5, -1.2, -4.0], [1.5, -1.2, -4.0], [1.5, 1.3, -4.0], [-1.5, 1.3, -4.0]]),
        ("plane_3_wall", [[1.5, -1.2, -0.5], [1.5, -1.2, -4.0], [1.5, 1.3, -4.0], [1.5, 1.3, -0.5]]),
        ("plane_4_table", [[-0.6, -0.45, -2.0], [0.4, -0.45, -2.0], [0.4, -0.45, -2.8], [-0.6, -0.45, -2.8]]),
    ]
    for i, (name, corners) in enumerate(quads):
        colour = (200, 190, 170) if textured else PLANE_COLOURS[i % len(PLANE_COLOURS)]
        mesh = trimesh.Trimesh(vertices=np.array(corners, float), faces=[[0, 1, 2], [0, 2, 3]], process=False)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile([*colour, 255], (2, 1)))
        scene.add_geometry(mesh, node_name=name, geom_name=name)
    return scene.export(file_type="glb")


ROOM_PITCH_DEG, ROOM_ROLL_DEG = 20.0, 6.0  # room_glb's camera 1: pitched down and rolled


def room_t_level_from_1() -> np.ndarray:
    """room_glb's camera 1 in the level frame (OpenCV axes, y straight down): pitched down, then rolled."""
    p, r = math.radians(-ROOM_PITCH_DEG), math.radians(ROOM_ROLL_DEG)
    Rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    Rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rx @ Rz
    return T


def room_glb(frame: str = "camera") -> bytes:
    """The product's own GLB (export/glb.py, options.frame `frame`) of the synthetic room corner of
    bench/scenes.py (floor 1.2 m below camera 1, two walls) seen by a tilted camera 1, with the truth as
    its gravity: the page's "upright" toggle must level its floor."""
    import torch

    from bench import scenes
    from plana3r_core.export import glb
    from plana3r_core.export.frame import export_frame
    from plana3r_core.planes.merge import merge_primitives
    from plana3r_core.reconstruction import Reconstruction, ViewResult
    from plana3r_core.room.frame import Gravity

    T_1_from_L = np.linalg.inv(room_t_level_from_1())
    prims = scenes.room_scene((8, 6), views=1).transformed(torch.as_tensor(T_1_from_L), 0)
    merged = merge_primitives(prims)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    z = np.zeros((480, 640), np.float32)
    view = ViewResult(0, 640, 480, K, np.eye(4), np.zeros((480, 640, 3), np.uint8), z, z[..., None], z)
    recon = Reconstruction(
        "synthetic", [view], prims, merged.planes, merged.primitive_plane, merged.flattened
    )
    R = T_1_from_L[:3, :3]
    axes = (R @ np.eye(3)[[0, 2]].T).T  # the room's x and z axes
    truth = {"source": "lines", "confidence": 0.9, "n_segments": 80, "reason": "the fixture's truth"}
    recon.gravity = Gravity(up=R @ [0, -1.0, 0], axes=axes, floor_height_m=1.2, **truth)
    return glb.export_glb(recon, frame=export_frame(recon, frame))


def overlay_png(width: int, height: int, k: int) -> bytes:
    img = np.zeros((height, width, 3), np.uint8)
    img[: height // 2] = PLANE_COLOURS[(k + 1) % 4]
    img[height // 2 :] = PLANE_COLOURS[k % 4]
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def result_json(job: FakeJob) -> dict[str, Any]:
    views = []
    for k, (w, h) in enumerate(job.sizes):
        T = np.eye(4)
        T[:3, :3] = _rot_y(-10.0 * k)
        T[:3, 3] = [0.25 * k, 0.0, 0.05 * k]
        half = math.radians(-10.0 * k) / 2
        q = [math.cos(half), 0.0, math.sin(half), 0.0]
        if q[0] < 0:
            q = [-v for v in q]
        f = w / 2 / math.tan(math.radians(30))
        views.append(
            {
                "index": k,
                "width": w,
                "height": h,
                "K": [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]],
                "T_1_from_k": T.tolist(),
                "quaternion_wxyz": q,
                "translation_m": T[:3, 3].tolist(),
                "num_planes": 4,
                "twoview": None
                if k == 0
                else {
                    "pose_source": "matches",
                    "pose_reason": "essential matrix",
                    "inliers": 123,
                    "matches": 150,
                },  # fmt: skip
            }
        )
    return {
        **_scale_fields(job),
        "model": job.options.get("model", "tiny"),
        "views": views,
        "planes": [{"id": i + 1, "colour": list(c)} for i, c in enumerate(PLANE_COLOURS)],
        "counts": {"planes": 4, "primitives": 37},
    }


def _scale_fields(job: FakeJob) -> dict[str, Any]:
    """result.json's scale_source / scale / scale_warning for the job's options.scale, shaped like the real
    one (docs/api.md "Known scale"); a known distance whose distance_m is 13 m is "on no plane" (the warning
    the page must show)."""
    hint = job.options.get("scale")
    if not hint:
        return {"scale_source": "network", "scale": {"factor": 1.0, "network_m": 0.255, "hint_m": None},
                "scale_warning": None}  # fmt: skip
    kind = next(k for k in ("baseline_m", "known_distance", "poses") if k in hint)
    if kind == "known_distance" and hint[kind]["distance_m"] == 13.0:
        return {
            "scale_source": "network",
            "scale": {"factor": 1.0, "network_m": 1.1, "hint_m": 13.0},
            "scale_warning": "known distance not used, network scale kept: pixel [3, 4] falls on no plane",
        }
    value = {"baseline_m": lambda h: h, "known_distance": lambda h: h["distance_m"], "poses": lambda h: 0.3}
    hint_m = float(value[kind](hint[kind]))
    source = {"baseline_m": "baseline", "known_distance": "known_distance", "poses": "poses"}[kind]
    return {"scale_source": source, "scale": {"factor": hint_m / 1.1, "network_m": 1.1, "hint_m": hint_m,
            "ratio": hint_m / 1.1}, "scale_warning": None}  # fmt: skip


class FakeApi:
    """`with FakeApi(api_key=...) as api: api.url` — a threaded HTTP server on a free loopback port."""

    def __init__(
        self,
        api_key: str | None = None,
        fov_models: tuple[str, ...] = ("plana3r-v2",),
        fail_stage: str | None = None,
        room: bool = False,
        glb: bytes | None = None,
    ):
        self.api_key = api_key
        self.fail_stage = fail_stage  # a job fails (with a problem body) when it reaches this stage
        self.room = room  # scene.glb: the product's GLB of a tilted synthetic room (`room_glb`)
        self.glb = glb  # scene.glb: these bytes (a real reconstruction's GLB, for the docs' screenshots)
        self.fov_models = list(fov_models)
        self.jobs: dict[str, FakeJob] = {}
        self.requests: list[tuple[str, str, dict[str, str]]] = []
        self.lock = threading.Lock()
        self.server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}"

    def __enter__(self) -> FakeApi:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()

    # ------------------------------------------------------------------ request handling
    def _handler(self) -> type[BaseHTTPRequestHandler]:
        api = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:  # keep pytest output quiet
                pass

            def do_GET(self) -> None:
                api.dispatch(self, "GET")

            def do_POST(self) -> None:
                api.dispatch(self, "POST")

            def do_DELETE(self) -> None:
                api.dispatch(self, "DELETE")

        return Handler

    def send(self, h: BaseHTTPRequestHandler, status: int, body: bytes, ctype: str, **headers: str) -> None:
        h.send_response(status)
        h.send_header("Content-Type", ctype)
        h.send_header("Content-Length", str(len(body)))
        for k, v in headers.items():
            h.send_header(k.replace("_", "-"), v)
        h.end_headers()
        h.wfile.write(body)

    def json(self, h: BaseHTTPRequestHandler, status: int, obj: Any, **headers: str) -> None:
        self.send(h, status, json.dumps(obj).encode(), "application/json", **headers)

    def problem(
        self, h: BaseHTTPRequestHandler, status: int, slug: str, title: str, detail: str, **extra: Any
    ) -> None:
        body = {
            "type": f"https://plana3r.dev/problems/{slug}",
            "title": title,
            "status": status,
            "detail": detail,
            "instance": h.path,
            **extra,
        }
        self.send(h, status, json.dumps(body).encode(), "application/problem+json")

    def dispatch(self, h: BaseHTTPRequestHandler, method: str) -> None:
        path = h.path.split("?")[0]
        with self.lock:
            self.requests.append((method, path, dict(h.headers)))
        if method == "GET" and path == "/":
            return self.send(h, 200, (STATIC / "index.html").read_bytes(), "text/html; charset=utf-8")
        if method == "GET" and path.startswith("/static/"):
            return self.static(h, path[len("/static/") :])
        if not path.startswith("/v1/"):
            return self.problem(h, 404, "not-found", "Not found", f"no route {path}")
        if self.api_key and h.headers.get("Authorization") != f"Bearer {self.api_key}":
            return self.problem(
                h, 401, "unauthorized", "Missing or invalid API key", "a valid API key is needed"
            )
        parts = path.strip("/").split("/")[1:]  # after v1
        if parts == ["models"] and method == "GET":
            models = [{"name": m, "predicts_fov": m in self.fov_models} for m in ("tiny", "plana3r-v2")]
            return self.json(h, 200, {"data": models, "auth": bool(self.api_key)})
        if parts == ["jobs"] and method == "POST":
            return self.submit(h)
        if parts == ["jobs"] and method == "GET":
            jobs = sorted(self.jobs.values(), key=lambda j: -j.created_at)
            return self.json(h, 200, {"data": [self.body(j) for j in jobs], "next_cursor": None})
        job = self.jobs.get(parts[1]) if len(parts) >= 2 and parts[0] == "jobs" else None
        if job is None:
            return self.problem(h, 404, "job-not-found", "Job not found", "no such job")
        rest = "/".join(parts[2:])
        if not rest and method == "GET":
            self.advance(job)
            return self.json(h, 200, self.body(job))
        if not rest and method == "DELETE":
            job.status = "canceled"
            return self.json(h, 200, self.body(job))
        if job.status != "succeeded":
            return self.problem(h, 409, "job-not-finished", "Job has no result yet", f"job is {job.status}")
        if rest == "result":
            return self.json(h, 200, result_json(job))
        if rest in job.artifacts:
            ctype = "model/gltf-binary" if rest.endswith(".glb") else mimetypes.guess_type(rest)[0] or "x"
            return self.send(h, 200, job.artifacts[rest], ctype)
        return self.problem(h, 404, "artifact-not-found", "Artifact not found", f"no artifact {rest}")

    def static(self, h: BaseHTTPRequestHandler, rel: str) -> None:
        target = (STATIC / rel).resolve()
        if STATIC.resolve() not in target.parents or not target.is_file():
            return self.problem(h, 404, "not-found", "Not found", rel)
        ctype = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}.get(
            target.suffix, "text/plain"
        )
        self.send(h, 200, target.read_bytes(), ctype)

    def submit(self, h: BaseHTTPRequestHandler) -> None:
        raw = h.rfile.read(int(h.headers.get("Content-Length", 0)))
        msg = BytesParser(policy=default_policy).parsebytes(
            f"Content-Type: {h.headers['Content-Type']}\r\n\r\n".encode() + raw
        )
        fields: dict[str, list[Any]] = {}
        for part in msg.iter_parts():
            name = part.get_param("name", header="content-disposition")
            fields.setdefault(name, []).append(part)
        images = fields.get("images", [])
        if not 2 <= len(images) <= 16:
            return self.problem(
                h,
                422,
                "invalid-image-count",
                "Wrong number of images",
                f"{len(images)} images given; 2 to 16 are needed",
            )
        sizes = []
        for i, part in enumerate(images):
            try:
                with open_image(part.get_payload(decode=True)) as img:  # the service's orientation rule
                    stored = img.size
                    img.load()
                    sizes.append(upright_size(img, stored))
            except Exception:
                return self.problem(
                    h,
                    422,
                    "invalid-image",
                    "Image cannot be used",
                    f"image {i} is not a readable JPEG, PNG or WebP image",
                    index=i,
                )
        options = json.loads(fields["options"][0].get_content()) if "options" in fields else {}
        intrinsics = json.loads(fields["intrinsics"][0].get_content()) if "intrinsics" in fields else None
        job = FakeJob(secrets.token_urlsafe(18), time.time(), len(images), sizes, intrinsics, options)
        job.artifacts["scene.glb"] = (
            self.glb
            if self.glb is not None
            else room_glb(options.get("frame", "camera"))
            if self.room
            else scene_glb()
        )
        if "glb_textured" in options.get("outputs", []):
            job.artifacts["scene_textured.glb"] = scene_glb(textured=True)
        job.artifacts["primitives.ply"] = b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n"
        exports = {"colmap": "colmap.zip", "nerfstudio": "nerfstudio.zip", "pointcloud": "pointcloud.ply",
                   "usdz": "scene.usdz"}  # fmt: skip
        for output, name in exports.items():  # the exports for other tools: placeholder bytes
            if output in options.get("outputs", []):
                job.artifacts[name] = f"fake {name}".encode()
        for k, (w, hh) in enumerate(sizes):
            for name in VIEW_NAMES:
                job.artifacts[f"views/{k}/{name}.png"] = overlay_png(w // 4, hh // 4, k)
        self.jobs[job.id] = job
        self.json(h, 202, self.body(job), Location=f"/v1/jobs/{job.id}")

    def advance(self, job: FakeJob) -> None:
        """Each poll moves the job one stage on."""
        if job.status in ("succeeded", "canceled", "failed"):
            return
        job.polls += 1
        job.status = "running" if job.polls <= len(JOB_STAGES) else "succeeded"
        if self.fail_stage and job.polls <= len(JOB_STAGES) and JOB_STAGES[job.polls - 1] == self.fail_stage:
            job.status = "failed"

    def body(self, job: FakeJob) -> dict[str, Any]:
        base = f"/v1/jobs/{job.id}"
        running = job.status == "running"
        stage = (
            JOB_STAGES[min(job.polls, len(JOB_STAGES)) - 1]
            if running
            else ("done" if job.status == "succeeded" else "queued")
        )
        body: dict[str, Any] = {
            "id": job.id,
            "status": job.status,
            "created_at": datetime.fromtimestamp(job.created_at, tz=UTC).isoformat(),
            "progress": {"stage": stage, "fraction": min(job.polls, len(JOB_STAGES)) / len(JOB_STAGES)},
            "links": {"self": base},
        }
        if job.status == "failed":
            body["error"] = {
                "type": "https://plana3r.dev/problems/job-failed",
                "title": "Reconstruction failed",
                "status": 500,
                "detail": f"the {self.fail_stage} stage failed: no planes could be fitted",
            }
        if job.status == "succeeded":  # the shape of service/schemas.py JobLinks
            links = body["links"]
            for name, (field_name, path) in ARTIFACT_LINKS.items():
                if name in job.artifacts or name == "result.json":  # result.json is made on request
                    links[field_name] = f"{base}/{path}"
            links["views"] = [
                {n: f"{base}/views/{k}/{n}.png" for n in VIEW_NAMES} for k in range(job.n_images)
            ]
        return body
