"""scene.glb: one named mesh node per plane instance plus camera frusta, metric, via trimesh.

Node tree:

    opencv_to_gltf            matrix diag(1, -1, -1, 1): a proper rotation (180° about x), never a mirror
    ├── plane_001 ...         vertices in camera 1's OpenCV frame (metres): the member rectangles snapped
    │                         onto the instance plane, 2 triangles each, wound counter-clockwise seen from
    │                         the side the normal faces; COLOR_0 = palette colour; extras = plane params
    └── camera_0 ...          matrix T_1_from_k; child mesh = frustum lines in camera k's frame

Vertices are never re-centred or re-scaled.  `scenes[0].extras` records the frame and pose conventions and
the per-plane parameters; materials are double-sided (planes are thin).  The textured variant maps each
plane onto the view where it covers the most pixels (UV = projection into that view, image as texture).
"""

from __future__ import annotations

import io
import logging
from typing import Any

import numpy as np
import trimesh
from PIL import Image

from plana3r_core.merge import PlaneInstance, as_float64
from plana3r_core.primitives import Primitives
from plana3r_core.reconstruction import Reconstruction

log = logging.getLogger(__name__)

GLTF_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
ROOT = "opencv_to_gltf"
FRUSTUM_DEPTH_M = 0.25
FRUSTUM_RGBA = [0.9, 0.1, 0.1, 1.0]
TEXTURE_MAX_SIDE = 1024
_CORNERS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)


def rectangle_arrays(prims: Primitives) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres [P, 3], rotations [P, 3, 3], radii [P, 2]) as float64 numpy, computed once per export."""
    C = as_float64(prims.centers)
    R = as_float64(prims.rotations)
    r = as_float64(prims.radii)
    return C, R, r


def plane_mesh_arrays(
    rects: tuple[np.ndarray, np.ndarray, np.ndarray], members: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [4m, 3] and faces [2m, 3] of the member rectangles (CCW seen from the normal side)."""
    C, R, r = (a[members] for a in rects)
    local = _CORNERS[None] * r[:, None, :]  # [m, 4, 2]
    # R[:, :, :2] @ local per corner, written out (numpy's einsum is several times slower here)
    V = C[:, None, :] + (R[:, None, :, 0] * local[:, :, 0:1] + R[:, None, :, 1] * local[:, :, 1:2])
    base = 4 * np.arange(len(members))[:, None]
    F = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], 1).reshape(-1, 3)
    return V.reshape(-1, 3), F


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


def _scene_extras(recon: Reconstruction) -> dict[str, Any]:
    return {
        "generator": "plana3r",
        "model": recon.model,
        "units": "meters",
        "frame": "camera1_opencv",
        "frame_note": "vertices are in camera 1's OpenCV frame (x right, y down, z forward); the root node "
        "opencv_to_gltf rotates them into glTF axes (+y up, -z forward)",
        "gltf_from_opencv": GLTF_FROM_OPENCV.tolist(),
        "pose_convention": "camera_k node matrix = T_1_from_k (camera-k -> camera-1, metres)",
        "plane_convention": "normal . X + offset_m = 0 in camera 1's OpenCV frame, normal facing the cameras",
        "planes": [plane_extras(p) for p in recon.planes],
    }


def build_scene(recon: Reconstruction, textured: bool = False) -> trimesh.Scene:
    prims = recon.plane_primitives if recon.plane_primitives is not None else recon.primitives
    scene = trimesh.Scene(base_frame="world")
    scene.metadata.update(_scene_extras(recon))
    scene.graph.update(frame_to=ROOT, frame_from="world", matrix=GLTF_FROM_OPENCV)
    textures = _texture_images(recon) if textured else {}
    rects = rectangle_arrays(prims)
    for plane in recon.planes:
        V, F = plane_mesh_arrays(rects, plane.members)
        name = f"plane_{plane.id:03d}"
        if textured and plane.pixel_counts and max(plane.pixel_counts.values()) > 0:
            k = max(sorted(plane.pixel_counts), key=lambda v: plane.pixel_counts[v])
            visual = _texture_visual(recon, k, V, textures[k])
        else:
            rgba = np.array([*plane.colour, 255], np.uint8)
            visual = trimesh.visual.ColorVisuals(vertex_colors=np.tile(rgba, (len(V), 1)))
        mesh = trimesh.Trimesh(vertices=V, faces=F, visual=visual, process=False, validate=False)
        mesh.metadata.update(plane_extras(plane))
        scene.add_geometry(
            mesh, node_name=name, geom_name=name, parent_node_name=ROOT, metadata=plane_extras(plane)
        )
    for view in recon.views:
        name = f"camera_{view.index}"
        extras = {
            "view_index": view.index,
            "width": view.width,
            "height": view.height,
            "K": np.asarray(view.K, float).tolist(),
            "T_1_from_k": np.asarray(view.T_1_from_k, float).tolist(),
        }
        scene.graph.update(
            frame_to=name, frame_from=ROOT, matrix=np.asarray(view.T_1_from_k, float), metadata=extras
        )
        segs = frustum_segments(np.asarray(view.K, float), view.width, view.height, FRUSTUM_DEPTH_M)
        path = trimesh.load_path(segs)
        path.metadata.update({"view_index": view.index})
        scene.add_geometry(
            path, node_name=f"{name}_frustum", geom_name=f"{name}_frustum", parent_node_name=name
        )
    return scene


def _texture_images(recon: Reconstruction) -> dict[int, Image.Image]:
    out = {}
    for view in recon.views:
        img = Image.fromarray(np.ascontiguousarray(view.image[..., :3]).astype(np.uint8))
        scale = TEXTURE_MAX_SIDE / max(img.size)
        if scale < 1:
            img = img.resize(
                (max(1, round(img.width * scale)), max(1, round(img.height * scale))), Image.BILINEAR
            )
        out[view.index] = img
    return out


def _texture_visual(
    recon: Reconstruction, k: int, V: np.ndarray, image: Image.Image
) -> trimesh.visual.TextureVisuals:
    view = recon.views[k]
    T_k_from_1 = np.linalg.inv(np.asarray(view.T_1_from_k, float))
    Xk = V @ T_k_from_1[:3, :3].T + T_k_from_1[:3, 3]
    z = np.maximum(Xk[:, 2], 1e-6)
    uvw = Xk @ np.asarray(view.K, float).T
    u, v = uvw[:, 0] / z, uvw[:, 1] / z
    # pixel centres at integer coordinates: texture coordinate = (u + 0.5) / W.  trimesh keeps UVs with v up
    # (OBJ convention) and writes 1 - v on export, so the file gets glTF's v-down (v + 0.5) / H
    uv = np.stack([(u + 0.5) / view.width, 1.0 - (v + 0.5) / view.height], 1).clip(0, 1)
    material = trimesh.visual.material.PBRMaterial(
        name=f"view_{k}", baseColorTexture=image, metallicFactor=0.0, roughnessFactor=1.0, doubleSided=True
    )
    return trimesh.visual.TextureVisuals(uv=uv, material=material)


def _postprocess(tree: dict[str, Any]) -> None:
    """Shared materials: a double-sided matte one for the vertex-coloured planes, red for the frusta."""
    materials = tree.setdefault("materials", [])
    plane_mat = len(materials)
    materials.append(
        {
            "name": "plane",
            "doubleSided": True,
            "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 1.0},
        }
    )
    line_mat = len(materials)
    materials.append(
        {"name": "frustum", "pbrMetallicRoughness": {"baseColorFactor": FRUSTUM_RGBA, "metallicFactor": 0.0}}
    )
    for mesh in tree.get("meshes", []):
        for prim in mesh.get("primitives", []):
            mode = prim.get("mode", 4)
            if mode == 4 and "COLOR_0" in prim.get("attributes", {}):
                prim["material"] = plane_mat
            elif mode in (1, 3):
                prim["material"] = line_mat
    # drop materials nothing references any more (trimesh's default one)
    prims = [p for m in tree.get("meshes", []) for p in m.get("primitives", [])]
    keep = sorted({p["material"] for p in prims if "material" in p})
    remap = {old: new for new, old in enumerate(keep)}
    tree["materials"] = [materials[i] for i in keep]
    for prim in prims:
        if "material" in prim:
            prim["material"] = remap[prim["material"]]
    if not tree["materials"]:
        del tree["materials"]


def export_glb(recon: Reconstruction, textured: bool = False) -> bytes:
    """The GLB bytes of a reconstruction (planes must have been built)."""
    scene = build_scene(recon, textured=textured)
    data = trimesh.exchange.gltf.export_glb(scene, tree_postprocessor=_postprocess)
    log.debug("GLB: %d planes, %d views, %d bytes", len(recon.planes), len(recon.views), len(data))
    return data


def read_glb_json(data: bytes) -> dict[str, Any]:
    """The JSON chunk of a GLB (for inspection and tests)."""
    import json
    import struct

    magic, version, _ = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2:
        raise ValueError("not a glTF 2.0 binary")
    length, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON":
        raise ValueError("first GLB chunk is not JSON")
    return json.loads(io.BytesIO(data[20 : 20 + length]).read())
