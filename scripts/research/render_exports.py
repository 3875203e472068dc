"""Render the exported point cloud next to the GLB from one viewpoint, to see that they line up.

    python scripts/research/render_exports.py tests/data/real/demon_tum_rgbd/pair_00001 \
        --out docs/img/exports_pointcloud_vs_glb.png

Runs the pipeline (tiny model, as `plana3r reconstruct`) on the pair, writes `pointcloud.ply` and
`scene.glb` with the exporters, reads them back from the files (the PLY by its header, the GLB with trimesh)
and draws three panels from a virtual camera behind and above camera 1, with a plain z-buffered software
projection (numpy): the point cloud in the photos' colours, the point cloud in its `plane_id` colours (the
palette the GLB uses), and the GLB's planes. Where the planes of the GLB and the plane-coloured points agree
in place and colour, the two exports line up.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

W, H = 480, 360


def read_ply(data: bytes) -> np.ndarray:
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    types = {"float": "<f4", "uchar": "u1", "int": "<i4", "ushort": "<u2"}
    count = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    fields = [(h.split()[2], types[h.split()[1]]) for h in header if h.startswith("property")]
    return np.frombuffer(data, np.dtype(fields), count, end)


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_v_from_1 of an OpenCV camera at `centre` looking at `target` (camera 1's down = +y kept down)."""
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: the virtual camera's axes in camera 1's frame
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ centre
    return T


def project(X: np.ndarray, T: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Xv = X @ T[:3, :3].T + T[:3, 3]
    x = Xv @ K.T
    return x[:, :2] / np.maximum(x[:, 2:], 1e-9), Xv[:, 2]


def draw_points(X, rgb, T, K, radius=1) -> np.ndarray:
    uv, z = project(X, T, K)
    img = np.full((H, W, 3), 255, np.uint8)
    zbuf = np.full((H, W), np.inf)
    order = np.argsort(-z)  # far first: nearer points overwrite
    for du in range(-radius, radius + 1):
        for dv in range(-radius, radius + 1):
            u = np.rint(uv[order, 0]).astype(int) + du
            v = np.rint(uv[order, 1]).astype(int) + dv
            ok = (z[order] > 0.05) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
            u, v, zz, c = u[ok], v[ok], z[order][ok], rgb[order][ok]
            closer = zz < zbuf[v, u]
            zbuf[v[closer], u[closer]] = zz[closer]
            img[v[closer], u[closer]] = c[closer]
    return img


def draw_triangles(V, F, colours, T, K) -> np.ndarray:
    uv, z = project(V, T, K)
    img = np.full((H, W, 3), 255, np.uint8)
    zbuf = np.full((H, W), np.inf)
    for f, c in zip(F, colours, strict=True):
        if (z[f] <= 0.05).any():
            continue
        p = uv[f]
        lo = np.floor(p.min(0)).astype(int).clip([0, 0], [W - 1, H - 1])
        hi = np.ceil(p.max(0)).astype(int).clip([0, 0], [W - 1, H - 1])
        if (hi < lo).any():
            continue
        gu, gv = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        q = np.stack([gu.ravel(), gv.ravel()], 1).astype(float)
        a, b, cc = p
        den = (b[1] - cc[1]) * (a[0] - cc[0]) + (cc[0] - b[0]) * (a[1] - cc[1])
        if abs(den) < 1e-12:
            continue
        w0 = ((b[1] - cc[1]) * (q[:, 0] - cc[0]) + (cc[0] - b[0]) * (q[:, 1] - cc[1])) / den
        w1 = ((cc[1] - a[1]) * (q[:, 0] - cc[0]) + (a[0] - cc[0]) * (q[:, 1] - cc[1])) / den
        w2 = 1 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        if not inside.any():
            continue
        zi = 1.0 / (w0 / z[f[0]] + w1 / z[f[1]] + w2 / z[f[2]])  # perspective-correct depth
        u, v, zi = q[inside, 0].astype(int), q[inside, 1].astype(int), zi[inside]
        closer = zi < zbuf[v, u]
        zbuf[v[closer], u[closer]] = zi[closer]
        img[v[closer], u[closer]] = c
    return img


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pair", type=Path, help="a fixture folder with scene.json, rgb/, intrinsics")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    import trimesh

    from plana3r_core.export import glb, pointcloud
    from plana3r_core.inputs.preprocess import load_image
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct
    from plana3r_core.planes import palette

    scene = json.loads((args.pair / "scene.json").read_text())
    images = [load_image(args.pair / f["rgb"]) for f in scene["frames"][:2]]
    K = np.array(scene["K"], float)
    recon = reconstruct(images, [K, K], load_model("tiny"), ReconstructOptions())
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "pointcloud.ply").write_bytes(pointcloud.pointcloud_ply(recon))
        (Path(d) / "scene.glb").write_bytes(glb.export_glb(recon))
        pts = read_ply((Path(d) / "pointcloud.ply").read_bytes())
        mesh_scene = trimesh.load(Path(d) / "scene.glb")
    X = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    photo = np.stack([pts["red"], pts["green"], pts["blue"]], 1)
    ids = pts["plane_id"].astype(np.int64)
    plane_rgb = np.where(ids[:, None] > 0, palette.colours(np.maximum(ids, 1)), 200).astype(np.uint8)

    # the GLB's plane meshes, back from glTF axes into camera 1's OpenCV frame
    V, F, C = [], [], []
    for name in mesh_scene.graph.nodes_geometry:
        if not name.startswith("plane_"):
            continue
        T_world, geom = mesh_scene.graph.get(name)
        m = mesh_scene.geometry[geom]
        Vg = trimesh.transform_points(m.vertices, T_world) @ glb.GLTF_FROM_OPENCV[:3, :3]
        F.append(m.faces + sum(len(v) for v in V))
        V.append(Vg)
        C.append(np.asarray(m.visual.vertex_attributes["color"])[m.faces[:, 0], :3])  # COLOR_0
    V, F, C = np.concatenate(V), np.concatenate(F), np.concatenate(C)

    target = np.median(X, 0)
    centre = np.array([0.9, -0.7, 0.0]) - 0.45 * target  # to the right, above and behind camera 1
    T = look_at(centre, target)
    Kv = np.array([[0.9 * W, 0, (W - 1) / 2], [0, 0.9 * W, (H - 1) / 2], [0, 0, 1]])
    panels = [
        ("pointcloud.ply, photo colours", draw_points(X, photo, T, Kv)),
        ("pointcloud.ply, plane_id colours", draw_points(X, plane_rgb, T, Kv)),
        ("scene.glb planes", draw_triangles(V, F, C, T, Kv)),
    ]
    out = Image.new("RGB", (3 * W + 20, H + 24), "white")
    draw = ImageDraw.Draw(out)
    for i, (label, img) in enumerate(panels):
        out.paste(Image.fromarray(img), (i * (W + 10), 24))
        draw.text((i * (W + 10) + 6, 6), label, fill=(0, 0, 0))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    out.save(args.out, optimize=True)
    sys.stdout.write(
        f"wrote {args.out}: {len(X)} points, {len(F)} triangles, viewpoint {centre.round(3).tolist()}\n"
    )


if __name__ == "__main__":
    main()
