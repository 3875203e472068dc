"""Non-planar clutter of the synthetic rooms (plana3r_core/data/clutter.py + raycast.py, issue 17)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from plana3r_core.data import generate_pair
from plana3r_core.data.cameras import look_rotation, pose
from plana3r_core.data.clutter import add_clutter
from plana3r_core.data.raycast import pixel_rays, raycast
from plana3r_core.data.scene import KIND_CAP, KIND_CYLINDER, KIND_SPHERE, Clutter, SceneConfig, generate_scene
from plana3r_core.data.synthetic import SyntheticConfig

K = np.array([[200.0, 0, 127.5], [0, 200.0, 95.5], [0, 0, 1]])
H, W = 192, 256


def _scene_with(clutter: Clutter):
    scene = generate_scene(
        np.random.default_rng(0), dataclasses.replace(SceneConfig(), furniture_count=(0, 0))
    )
    return dataclasses.replace(scene, clutter=clutter)


def _one(kind: int, center, radius: float, height: float = 0.0, plane: int = 0) -> Clutter:
    return Clutter(
        kind=np.array([kind]), center=np.array([center], float), radius=np.array([radius]),
        height=np.array([height]), plane_id=np.array([plane]), material=np.zeros((1, 12)),
    )  # fmt: skip


def _camera_at(eye, target):
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    return pose(look_rotation(target - eye), eye)


def _points(hits) -> torch.Tensor:
    return pixel_rays(K, H, W).reshape(H, W, 3) * hits.depth[..., None].double()


def test_sphere_hits_are_exact_and_normals_point_out_of_it():
    c = np.array([0.0, 0.0, 0.3])
    scene = _scene_with(_one(KIND_SPHERE, c, 0.3))
    T = _camera_at([1.5, 0.2, 1.2], c)
    hits = raycast(scene, K, T, H, W)
    on = hits.rect >= len(scene)
    assert int(on.sum()) > 500
    Xw = hits.point_world[on].double()
    dist = (Xw - torch.as_tensor(c)).norm(dim=-1)
    assert torch.allclose(dist, torch.full_like(dist, 0.3), atol=2e-4)
    # outward normal (camera frame) = (X - c) / r, facing the camera
    R = torch.as_tensor(T[:3, :3]).float()
    n_world = hits.normal_cam[on] @ R.T
    assert torch.allclose(n_world.double(), (Xw - torch.as_tensor(c)) / 0.3, atol=2e-3)
    # the centre pixel of the sphere is at distance |eye - c| - r along its ray
    z_c = (np.linalg.inv(T) @ np.append(c, 1))[2]
    u, v = (K @ (np.linalg.inv(T) @ np.append(c, 1))[:3] / z_c)[:2]
    ray = pixel_rays(K, H, W).reshape(H, W, 3)[round(v), round(u)]
    assert (
        abs(float(hits.depth[round(v), round(u)] * ray.norm()) - (np.linalg.norm([1.5, 0.2, 0.9]) - 0.3))
        < 0.02
    )


def test_cylinder_side_and_cap_are_exact_and_the_cap_is_a_plane():
    base = np.array([0.2, -0.1, 0.0])
    cl = Clutter(
        kind=np.array([KIND_CYLINDER, KIND_CAP]), center=np.array([base, base]),
        radius=np.array([0.25, 0.25]), height=np.array([0.6, 0.6]), plane_id=np.array([0, 99]),
        material=np.zeros((2, 12)),
    )  # fmt: skip
    scene = _scene_with(cl)
    T = _camera_at([1.6, 0.9, 1.4], base + [0, 0, 0.3])
    hits = raycast(scene, K, T, H, W)
    side = hits.rect == len(scene)
    cap = hits.rect == len(scene) + 1
    assert int(side.sum()) > 300 and int(cap.sum()) > 100
    Xs = hits.point_world[side].double() - torch.as_tensor(base)
    assert torch.allclose(
        Xs[:, :2].norm(dim=-1), torch.full((len(Xs),), 0.25, dtype=torch.float64), atol=2e-4
    )
    assert float(Xs[:, 2].min()) >= -1e-4 and float(Xs[:, 2].max()) <= 0.6 + 1e-4
    Xc = hits.point_world[cap].double() - torch.as_tensor(base)
    assert torch.allclose(Xc[:, 2], torch.full((len(Xc),), 0.6, dtype=torch.float64), atol=2e-4)
    assert float(Xc[:, :2].norm(dim=-1).max()) <= 0.25 + 1e-4
    # cap normal = world up (seen from above)
    R = torch.as_tensor(T[:3, :3]).float()
    assert torch.allclose(
        hits.normal_cam[cap] @ R.T, torch.tensor([0.0, 0.0, 1.0]).expand(int(cap.sum()), 3), atol=1e-4
    )


@pytest.fixture(scope="module")
def clutter_pairs():
    cfg = dataclasses.replace(SyntheticConfig(), clutter_count=(6, 12))
    return [generate_pair(s, cfg) for s in (1, 4, 9)]


def test_clutter_rooms_keep_the_gt_consistent(clutter_pairs):
    """Clutter is non-planar (plane id 0), its normals agree with the depth's finite differences, and view-1
    points land on view 2's depth through the GT pose, as everywhere else."""
    seen = 0
    for s in clutter_pairs:
        d1, K1 = s["depth"][0].double(), s["K"][0].double()
        rays = pixel_rays(K1.numpy(), *d1.shape).reshape(*d1.shape, 3)
        X = rays * d1[..., None]
        curved = s["plane_id"][0] == 0
        seen += int(curved.sum())
        # finite-difference normals of the back-projected depth on clutter pixels away from its silhouette
        du = X[1:-1, 2:] - X[1:-1, :-2]
        dv = X[2:, 1:-1] - X[:-2, 1:-1]
        nf = torch.linalg.cross(du, dv)
        nf = nf / nf.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        n = s["normal"][0].permute(1, 2, 0)[1:-1, 1:-1].double()
        inner = curved.clone()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                inner &= torch.roll(curved, (dy, dx), (0, 1))
        inner = inner[1:-1, 1:-1]
        if int(inner.sum()) > 50:
            cos = (nf[inner] * n[inner]).sum(-1).abs()
            assert float(cos.median()) > 0.99
        # reprojection into view 2 where it is visible agrees with view 2's depth
        T21 = torch.linalg.inv(s["T_1_from_2"].double())
        Y = X @ T21[:3, :3].T + T21[:3, 3]
        K2 = s["K"][1].double()
        pu = (K2[0, 0] * Y[..., 0] / Y[..., 2] + K2[0, 2]).round().long()
        pv = (K2[1, 1] * Y[..., 1] / Y[..., 2] + K2[1, 2]).round().long()
        h, w = d1.shape
        inside = (Y[..., 2] > 0.1) & (pu >= 0) & (pu < w) & (pv >= 0) & (pv < h)
        d2 = s["depth"][1][pv.clamp(0, h - 1), pu.clamp(0, w - 1)].double()
        ok = inside & curved
        # never in front of what view 2 sees (occlusion allowed), and mostly equal
        rel = (d2[ok] - Y[..., 2][ok]) / Y[..., 2][ok]
        if len(rel) > 50:
            assert float((rel > 0.05).float().mean()) < 0.02
            assert float((rel.abs() < 0.02).float().mean()) > 0.5
    assert seen > 500


def test_clutter_is_optional_and_deterministic(monkeypatch):
    import plana3r_core.data.synthetic as synthetic

    calls = []
    real_add = synthetic.add_clutter
    monkeypatch.setattr(synthetic, "add_clutter", lambda *a: calls.append(a[2]) or real_add(*a))
    plain = SyntheticConfig()
    assert plain.clutter_count == (0, 0)  # off by default
    cfg = dataclasses.replace(plain, clutter_count=(4, 8))
    off = generate_pair(7, plain)
    assert calls == []  # off: no clutter is placed ...
    on = generate_pair(7, cfg)
    assert calls and set(calls) == {(4, 8)}  # ... on: it is, with the configured counts
    assert not torch.equal(off["rgb"], on["rgb"])  # and the objects change the photos
    a, b = generate_pair(7, cfg), generate_pair(7, cfg)
    for k in ("rgb", "depth", "plane_id"):
        assert torch.equal(a[k], b[k])
    scene = add_clutter(generate_scene(np.random.default_rng(3)), np.random.default_rng(4), (5, 5))
    assert scene.clutter is not None and 5 <= len(scene.clutter) <= 10  # cylinders add a cap each
    assert len(scene.surface_material()) == len(scene) + len(scene.clutter)
    caps = scene.clutter.plane_id[scene.clutter.kind == KIND_CAP]
    assert (caps > scene.plane_id.max()).all() and len(set(caps)) == len(caps)
