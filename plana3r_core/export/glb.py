"""scene.glb: one named mesh node per plane instance plus camera frusta, metric.

Node tree:

    opencv_to_gltf            matrix diag(1, -1, -1, 1): a proper rotation (180° about x), never a mirror
    ├── plane_001 ...         vertices in camera 1's OpenCV frame (metres): the member rectangles snapped
    │                         onto the instance plane, 2 triangles each, wound counter-clockwise seen from
    │                         the side the normal faces; COLOR_0 = palette colour; extras = plane params
    └── camera_0 ...          matrix T_1_from_k; child mesh = frustum lines in camera k's frame

With `frame` gravity (options.frame, export/frame.py) the vertices and camera matrices are in the z-up
gravity world instead (T_world_from_1 applied) and the root is `zup_to_gltf` (-90° about x: world z ->
glTF +y), so the floor is glTF y = 0 where its height is known.

Vertices are never re-centred or re-scaled.  `scenes[0].extras` records the frame (export/frame.py's
`metadata`: the frame, world_from_camera1, the gravity and its T_world_from_1, which the page's "upright"
toggle uses), the pose conventions and the per-plane parameters; materials are double-sided (planes are
thin).  The textured variant maps each plane onto the view where it covers the most pixels (UV =
projection into that view, image as texture).

The GLB is assembled here (`_GltfBuilder`): the vertices of all planes are computed in one go with numpy
and written into one binary buffer through a few buffer views (indices, positions, colours, UVs, images);
one index run serves every plane (a plane of m rectangles uses its first 6m entries).
"""

from __future__ import annotations

import io
import json
import logging
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from PIL import Image

from plana3r_core.export.frame import ExportFrame, camera_frame
from plana3r_core.export.rectangles import rectangle_arrays, rectangle_corners
from plana3r_core.planes.merge import PlaneInstance
from plana3r_core.primitives import Primitives
from plana3r_core.reconstruction import Reconstruction, ViewResult

log = logging.getLogger(__name__)

GLTF_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
ROOT = "opencv_to_gltf"
ROOTS = {"camera": ROOT, "gravity": "zup_to_gltf"}  # the root node's name per export frame
FRUSTUM_DEPTH_M = 0.25
FRUSTUM_RGBA = [0.9, 0.1, 0.1, 1.0]
TEXTURE_MAX_SIDE = 1024

# glTF enums
_FLOAT, _UBYTE, _UINT = 5126, 5121, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_LINES, _TRIANGLES = 1, 4
_PLANE_MATERIAL = {
    "name": "plane",
    "doubleSided": True,
    "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 1.0},
}
_FRUSTUM_MATERIAL = {
    "name": "frustum",
    "pbrMetallicRoughness": {"baseColorFactor": FRUSTUM_RGBA, "metallicFactor": 0.0},
}


def plane_mesh_arrays(
    rects: tuple[np.ndarray, np.ndarray, np.ndarray], members: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [4m, 3] and faces [2m, 3] of the member rectangles (CCW seen from the normal side)."""
    C, R, r = (a[members] for a in rects)
    return rectangle_corners(C, R, r).reshape(-1, 3), _faces(len(members))


def _faces(m: int) -> np.ndarray:
    """[2m, 3] triangles of m rectangles stored as 4 consecutive vertices each."""
    base = 4 * np.arange(m)[:, None]
    return np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], 1).reshape(-1, 3)


def plane_extras(plane: PlaneInstance) -> dict[str, Any]:
    return {
        "plane_id": plane.id,
        "normal": [float(x) for x in plane.normal],
        "offset_m": float(plane.offset),
        "area_m2": float(plane.area_m2),
        "colour": list(plane.colour),
        "num_primitives": len(plane.members),
        "pixel_count": {str(k): int(v) for k, v in sorted(plane.pixel_counts.items())},
    }


def frustum_segments(K: np.ndarray, width: int, height: int, depth: float) -> np.ndarray:
    """[8, 2, 3] line segments of a frustum in the camera's OpenCV frame: 4 rays + the far rectangle."""
    corners_px = np.array(
        [[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]]
    )
    Kinv = np.linalg.inv(K)
    far = np.concatenate([corners_px, np.ones((4, 1))], 1) @ Kinv.T * depth
    origin = np.zeros(3)
    rays = [[origin, far[i]] for i in range(4)]
    rect = [[far[i], far[(i + 1) % 4]] for i in range(4)]
    return np.array(rays + rect)


def _scene_extras(recon: Reconstruction, frame: ExportFrame | None = None) -> dict[str, Any]:
    """The scene's extras; `recon` in `frame`'s world (ExportFrame.apply)."""
    frame = frame or camera_frame(recon)
    meta = frame.metadata()
    if frame.name == "camera":
        where = "camera 1's OpenCV frame (x right, y down, z forward)"
        pose = "camera_k node matrix = T_1_from_k (camera-k -> camera-1, metres)"
    else:
        where = "the z-up gravity world (X_world = world_from_camera1 X_camera1)"
        pose = "camera_k node matrix = T_world_from_k = world_from_camera1 T_1_from_k (camera-k -> world, m)"
    return {
        "generator": "plana3r",
        "model": recon.model,
        "units": "meters",
        **meta,
        "frame_note": f"vertices are in {where}; the root node {ROOTS[frame.name]} rotates them into glTF "
        "axes (+y up)" + ("" if frame.name == "camera" else "; " + frame.describe()),
        "gltf_from_opencv": GLTF_FROM_OPENCV.tolist(),
        "gltf_from_world": _4x4(frame.yup_from_world).tolist(),
        "pose_convention": pose,
        "plane_convention": f"normal . X + offset_m = 0 in {where}, normal facing the cameras",
        "planes": [plane_extras(p) for p in recon.planes],
    }


def _4x4(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


class _GltfBuilder:
    """Collects buffer views, accessors, meshes, nodes and materials; `glb()` packs the binary file."""

    def __init__(self) -> None:
        self.blobs: list[bytes] = []
        self.length = 0
        self.shared: dict[Any, int] = {}  # material key -> index (`shared_material`)
        self.tree: dict[str, Any] = {
            "asset": {"version": "2.0", "generator": "plana3r"},
            "bufferViews": [],
            "accessors": [],
            "meshes": [],
            "nodes": [],
            "materials": [],
        }

    def view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        """A buffer view of `data` (4-byte aligned in the buffer); its index.  Vertex attribute views are
        shared by several accessors, which glTF allows only with an explicit byteStride."""
        pad = -self.length % 4
        if pad:
            self.blobs.append(b"\0" * pad)
            self.length += pad
        entry: dict[str, Any] = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if target is not None:
            entry["target"] = target
        if stride is not None:
            entry["byteStride"] = stride
        self.blobs.append(data)
        self.length += len(data)
        self.tree["bufferViews"].append(entry)
        return len(self.tree["bufferViews"]) - 1

    def accessor(
        self, view: int, byte_offset: int, component: int, kind: str, count: int, lo: list, hi: list,
        normalized: bool = False,
    ) -> int:  # fmt: skip
        entry: dict[str, Any] = {
            "bufferView": view, "byteOffset": byte_offset, "componentType": component, "count": count,
            "type": kind, "min": lo, "max": hi,
        }  # fmt: skip
        if normalized:
            entry["normalized"] = True
        self.tree["accessors"].append(entry)
        return len(self.tree["accessors"]) - 1

    def material(self, entry: dict[str, Any]) -> int:
        self.tree["materials"].append(entry)
        return len(self.tree["materials"]) - 1

    def mesh(self, entry: dict[str, Any]) -> int:
        self.tree["meshes"].append(entry)
        return len(self.tree["meshes"]) - 1

    def node(self, entry: dict[str, Any]) -> int:
        self.tree["nodes"].append(entry)
        return len(self.tree["nodes"]) - 1

    def child(self, parent: int, entry: dict[str, Any]) -> int:
        """A new node, appended to `parent`'s children; its index."""
        node = self.node(entry)
        self.tree["nodes"][parent]["children"].append(node)
        return node

    def shared_material(self, key: Any, entry: dict[str, Any]) -> int:
        """The material registered under `key`, added (from `entry`) on first use."""
        if key not in self.shared:
            self.shared[key] = self.material(entry)
        return self.shared[key]

    def glb(self) -> bytes:
        tree = {k: v for k, v in self.tree.items() if v != []}
        if self.length:
            tree["buffers"] = [{"byteLength": self.length}]
        text = json.dumps(tree, separators=(",", ":"), allow_nan=False).encode()
        text += b" " * (-len(text) % 4)
        chunks = [struct.pack("<I4s", len(text), b"JSON"), text]
        if self.length:
            binary = b"".join(self.blobs)
            binary += b"\0" * (-len(binary) % 4)
            chunks += [struct.pack("<I4s", len(binary), b"BIN\0"), binary]
        body = b"".join(chunks)
        return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _column_major(T: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(T, np.float64).T.ravel()]


def _vec_bounds(a: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-run minima and maxima [runs, C] of the rows of a [N, C] (runs start at `starts`, non-empty)."""
    return np.minimum.reduceat(a, starts, 0), np.maximum.reduceat(a, starts, 0)


def export_glb(recon: Reconstruction, textured: bool = False, frame: ExportFrame | None = None) -> bytes:
    """The GLB bytes of a reconstruction (planes must have been built), in `frame`'s world (default: camera
    1's frame)."""
    frame = frame or camera_frame(recon)
    recon = frame.apply(recon)
    prims = recon.plane_primitives if recon.plane_primitives is not None else recon.primitives
    b = _GltfBuilder()
    root = b.node(
        {"name": ROOTS[frame.name], "children": [], "matrix": _column_major(_4x4(frame.yup_from_world))}
    )
    nonempty = [p for p in recon.planes if len(p.members)]
    if nonempty:
        _add_plane_meshes(b, root, recon, _plane_vertices(prims, nonempty), textured)
    for p in recon.planes:
        if not len(p.members):  # an instance without members has no geometry: a node with its extras only
            b.child(root, {"name": f"plane_{p.id:03d}", "extras": plane_extras(p)})
    if recon.views:
        _add_cameras(b, root, recon.views, "T_1_from_k" if frame.name == "camera" else "T_world_from_k")
    b.tree["scene"] = 0
    b.tree["scenes"] = [{"nodes": [root], "extras": _scene_extras(recon, frame)}]
    if not b.tree["nodes"][root]["children"]:
        del b.tree["nodes"][root]["children"]
    data = b.glb()
    log.debug("GLB: %d planes, %d views, %d bytes", len(recon.planes), len(recon.views), len(data))
    return data


@dataclass
class _PlaneVertices:
    """The vertices of every plane with members, in plane order: plane k owns 4·m[k] rows from vstart[k]."""

    planes: list[PlaneInstance]
    V: np.ndarray  # [4 sum(m), 3] float64 (texture coordinates are computed from these)
    V32: np.ndarray  # the same, float32 (what the file stores)
    m: np.ndarray  # [planes] member rectangles per plane
    vstart: np.ndarray  # [planes] first vertex of each plane
    lo: np.ndarray  # [planes, 3] per-plane float32 bounds (accessor min / max)
    hi: np.ndarray


def _plane_vertices(prims: Primitives, planes: list[PlaneInstance]) -> _PlaneVertices:
    """All planes' member rectangles as vertices, computed in one go."""
    m = np.array([len(p.members) for p in planes], np.int64)
    V, _ = plane_mesh_arrays(rectangle_arrays(prims), np.concatenate([p.members for p in planes]))
    V32 = V.astype(np.float32)
    vstart = 4 * (np.cumsum(m) - m)
    lo, hi = _vec_bounds(V32, vstart)
    return _PlaneVertices(planes, V, V32, m, vstart, lo, hi)


@dataclass
class _Textures:
    """Which planes are textured: plane -> TEXCOORD_0 accessor and source view, view -> texture index."""

    uv_of: dict[int, int] = field(default_factory=dict)
    best: dict[int, int] = field(default_factory=dict)
    image_index: dict[int, int] = field(default_factory=dict)


def _add_plane_meshes(
    b: _GltfBuilder, root: int, recon: Reconstruction, pv: _PlaneVertices, textured: bool
) -> None:
    """Buffer views shared by the planes (one index run, positions, texture data, colours), then one mesh
    node per plane."""
    faces = _faces(int(pv.m.max())).astype(np.uint32)
    idx_view = b.view(faces.tobytes(), _ELEMENT_ARRAY_BUFFER)
    pos_view = b.view(pv.V32.tobytes(), _ARRAY_BUFFER, 12)
    tex = _add_textures(b, recon, pv) if textured else _Textures()
    # vertex colours of the planes without a texture, in plane order
    rgba = np.array([[*p.colour, 255] for p in pv.planes], np.uint8)
    coloured = np.array([k not in tex.uv_of for k in range(len(pv.planes))])
    col_view = None
    if coloured.any():
        col_view = b.view(np.repeat(rgba[coloured], 4 * pv.m[coloured], axis=0).tobytes(), _ARRAY_BUFFER, 4)
    col_offset = 0
    for k, p in enumerate(pv.planes):
        count = int(4 * pv.m[k])
        position = b.accessor(
            pos_view, 12 * int(pv.vstart[k]), _FLOAT, "VEC3", count, pv.lo[k].tolist(), pv.hi[k].tolist()
        )
        attributes = {"POSITION": position}
        if k in tex.uv_of:
            attributes["TEXCOORD_0"] = tex.uv_of[k]
            mat = _view_material(b, tex.best[k], tex.image_index)
        else:
            attributes["COLOR_0"] = b.accessor(
                col_view, col_offset, _UBYTE, "VEC4", count, rgba[k].tolist(), rgba[k].tolist(), True
            )
            col_offset += 4 * count
            mat = b.shared_material("plane", _PLANE_MATERIAL)
        indices = b.accessor(idx_view, 0, _UINT, "SCALAR", int(6 * pv.m[k]), [0], [count - 1])
        extras = plane_extras(p)
        name = f"plane_{p.id:03d}"
        primitive = {"attributes": attributes, "indices": indices, "mode": _TRIANGLES, "material": mat}
        mesh = b.mesh({"name": name, "extras": extras, "primitives": [primitive]})
        b.child(root, {"name": name, "mesh": mesh, "extras": extras})


def texture_view(plane: PlaneInstance) -> int | None:
    """The view a plane is textured from: the one where it covers the most pixels (None: no pixels)."""
    if plane.pixel_counts and max(plane.pixel_counts.values()) > 0:
        return max(sorted(plane.pixel_counts), key=lambda v: plane.pixel_counts[v])
    return None


def _add_textures(b: _GltfBuilder, recon: Reconstruction, pv: _PlaneVertices) -> _Textures:
    """Texture each plane from the view where it covers the most pixels: one UV buffer view for all, then
    one PNG image (and texture) per view used."""
    tex = _Textures()
    textures = _texture_images(recon)
    for k, p in enumerate(pv.planes):
        view = texture_view(p)
        if view is not None:
            tex.best[k] = view
    if not tex.best:
        return tex
    order = sorted(tex.best)
    uvs = [_texture_uv(recon, tex.best[k], pv.V[pv.vstart[k] : pv.vstart[k] + 4 * pv.m[k]]) for k in order]
    uv_all = np.concatenate(uvs).astype(np.float32)
    uv_view = b.view(uv_all.tobytes(), _ARRAY_BUFFER, 8)
    offset = 0
    for k, uv in zip(order, uvs, strict=True):
        uv32 = uv_all[offset : offset + len(uv)]
        lo, hi = uv32.min(0).tolist(), uv32.max(0).tolist()
        tex.uv_of[k] = b.accessor(uv_view, 8 * offset, _FLOAT, "VEC2", len(uv), lo, hi)
        offset += len(uv)
    for view in sorted(set(tex.best.values())):
        png = _png(textures[view])
        b.tree.setdefault("images", []).append({"bufferView": b.view(png), "mimeType": "image/png"})
        b.tree.setdefault("textures", []).append({"source": len(b.tree["images"]) - 1})
        tex.image_index[view] = len(b.tree["textures"]) - 1
    return tex


def _view_material(b: _GltfBuilder, view: int, image_index: dict[int, int]) -> int:
    """The (shared) material textured with view `view`'s image."""
    pbr = {"baseColorTexture": {"index": image_index[view]}, "metallicFactor": 0.0, "roughnessFactor": 1.0}
    return b.shared_material(
        ("view", view), {"name": f"view_{view}", "doubleSided": True, "pbrMetallicRoughness": pbr}
    )


def _add_cameras(b: _GltfBuilder, root: int, views: list[ViewResult], pose_name: str = "T_1_from_k") -> None:
    """One node per camera (matrix: its pose in the world, `ViewResult.T_1_from_k` of the scene as moved by
    ExportFrame.apply) with its frustum lines as a child mesh node."""
    segs = [
        frustum_segments(np.asarray(v.K, float), v.width, v.height, FRUSTUM_DEPTH_M).reshape(-1, 3)
        for v in views
    ]
    F32 = np.concatenate(segs).astype(np.float32)
    f_view = b.view(F32.tobytes(), _ARRAY_BUFFER, 12)
    line_mat = b.shared_material("frustum", _FRUSTUM_MATERIAL)
    for k, view in enumerate(views):
        part = F32[16 * k : 16 * (k + 1)]
        pos = b.accessor(f_view, 12 * 16 * k, _FLOAT, "VEC3", 16, part.min(0).tolist(), part.max(0).tolist())
        name = f"camera_{view.index}"
        mesh = b.mesh(
            {
                "name": f"{name}_frustum",
                "primitives": [{"attributes": {"POSITION": pos}, "mode": _LINES, "material": line_mat}],
                "extras": {"view_index": view.index},
            }
        )
        T = np.asarray(view.T_1_from_k, float)
        camera: dict[str, Any] = {"name": name, "children": []}
        if not np.array_equal(T, np.eye(4)):
            camera["matrix"] = _column_major(T)
        camera["extras"] = {
            "view_index": view.index,
            "width": view.width,
            "height": view.height,
            "K": np.asarray(view.K, float).tolist(),
            pose_name: T.tolist(),
        }
        cam = b.child(root, camera)
        b.child(cam, {"name": f"{name}_frustum", "mesh": mesh})


def _texture_images(recon: Reconstruction) -> dict[int, np.ndarray]:
    """Per view, the RGB image as a texture (longest side at most TEXTURE_MAX_SIDE, bilinear)."""
    out = {}
    for view in recon.views:
        rgb = np.ascontiguousarray(view.image[..., :3]).astype(np.uint8)
        scale = TEXTURE_MAX_SIDE / max(rgb.shape[:2])
        if scale < 1:
            img = Image.fromarray(rgb)
            size = (max(1, round(img.width * scale)), max(1, round(img.height * scale)))
            rgb = np.asarray(img.resize(size, Image.BILINEAR))
        out[view.index] = rgb
    return out


def _png(rgb: np.ndarray) -> bytes:
    from plana3r_core.export.images import rgb_png

    return rgb_png(np.ascontiguousarray(rgb))


def _texture_uv(recon: Reconstruction, k: int, V: np.ndarray) -> np.ndarray:
    """[N, 2] glTF texture coordinates of vertices V (the frame of the views' poses) in view k."""
    view = recon.views[k]
    T_k_from_1 = np.linalg.inv(np.asarray(view.T_1_from_k, float))
    Xk = V @ T_k_from_1[:3, :3].T + T_k_from_1[:3, 3]
    z = np.maximum(Xk[:, 2], 1e-6)
    uvw = Xk @ np.asarray(view.K, float).T
    u, v = uvw[:, 0] / z, uvw[:, 1] / z
    # pixel centres at integer coordinates; glTF's texture origin is the image's top-left corner, v down
    return np.stack([(u + 0.5) / view.width, (v + 0.5) / view.height], 1).clip(0, 1)


def read_glb_json(data: bytes) -> dict[str, Any]:
    """The JSON chunk of a GLB (for inspection and tests)."""
    magic, version, _ = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2:
        raise ValueError("not a glTF 2.0 binary")
    length, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON":
        raise ValueError("first GLB chunk is not JSON")
    return json.loads(io.BytesIO(data[20 : 20 + length]).read())
