"""Plausible hand-held capture pairs inside a generated room.

Camera 1 stands at eye height (1.0–1.8 m) with a small pitch/roll; camera 2 is displaced by a baseline of
0.1–1.5 m (mostly horizontal) and either looks at the same fixation point (high overlap) or turns by a
yaw drawn from a wide mixture (down to no overlap at all).

Close-ups (`CameraConfig.close_prob`, off by default): camera 1 looks down at a furniture top (a desk or table
and the objects on it, `clutter.add_tabletop`) from 0.4-1.5 m, or at a furniture face or wall from the
front, as hand-held photos of desks and shelves do (the TUM desk scenes); camera 2 then moves by 0.05-0.5 m
and mostly keeps the same point in view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from plana3r_core.data.clutter import furniture_tops
from plana3r_core.data.scene import SceneRects


@dataclass(frozen=True)
class CameraConfig:
    width: int = 256
    height: int = 192
    hfov_deg: tuple[float, float] = (55.0, 75.0)
    eye_height: tuple[float, float] = (1.0, 1.8)
    pitch_deg: tuple[float, float] = (-10.0, 12.0)  # mean, std (negative = looking down)
    baseline: tuple[float, float] = (0.1, 1.5)
    fixate_prob: float = 0.4
    aim_prob: float = 0.6  # camera 1 aims at a piece of furniture
    wall_margin: float = 0.3
    # close-ups (off by default): this fraction of pairs photographs a furniture top (a desk, a table, with
    # the things on it) or a furniture face from close_distance metres, and moves by close_baseline
    close_prob: float = 0.0
    close_distance: tuple[float, float] = (0.4, 1.5)
    close_baseline: tuple[float, float] = (0.05, 0.5)


def intrinsics(rng: np.random.Generator, cfg: CameraConfig) -> np.ndarray:
    W, H = cfg.width, cfg.height
    fx = (W / 2) / math.tan(math.radians(rng.uniform(*cfg.hfov_deg)) / 2)
    fy = fx * rng.uniform(0.98, 1.02)
    cx = (W - 1) / 2 + rng.normal(0, 0.01 * W)
    cy = (H - 1) / 2 + rng.normal(0, 0.01 * H)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def look_rotation(forward: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """R_world_from_cam (OpenCV axes: x right, y down, z forward) for a world with z up."""
    f = forward / np.linalg.norm(forward)
    r = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(r) < 1e-6:
        r = np.array([1.0, 0.0, 0.0])
    r = r / np.linalg.norm(r)
    d = np.cross(f, r)
    c, s = math.cos(roll), math.sin(roll)
    r, d = c * r + s * d, -s * r + c * d
    return np.stack([r, d, f], axis=1)


def forward_from_angles(yaw: float, pitch: float) -> np.ndarray:
    return np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])


def pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def position_ok(scene: SceneRects, p: np.ndarray, margin: float) -> bool:
    Lx, Ly, Hc = scene.room
    if abs(p[0]) > Lx / 2 - margin or abs(p[1]) > Ly / 2 - margin or not (0.4 < p[2] < Hc - 0.3):
        return False
    m = 0.15
    return all(not (f[0] - m < p[0] < f[2] + m and f[1] - m < p[1] < f[3] + m) for f in scene.footprints)


def sample_first(scene: SceneRects, rng: np.random.Generator, cfg: CameraConfig) -> np.ndarray | None:
    Lx, Ly, _ = scene.room
    for _ in range(50):
        p = np.array(
            [rng.uniform(-Lx / 2, Lx / 2), rng.uniform(-Ly / 2, Ly / 2), rng.uniform(*cfg.eye_height)]
        )
        if not position_ok(scene, p, cfg.wall_margin):
            continue
        pitch = math.radians(float(np.clip(rng.normal(*cfg.pitch_deg), -40, 25)))
        yaw = rng.uniform(-math.pi, math.pi)
        if scene.footprints and rng.random() < cfg.aim_prob:  # people photograph things, not blank walls
            f = scene.footprints[int(rng.integers(len(scene.footprints)))]
            target = np.array([(f[0] + f[2]) / 2, (f[1] + f[3]) / 2])
            if np.linalg.norm(target - p[:2]) > 0.5:
                d = target - p[:2]
                yaw = math.atan2(d[1], d[0]) + math.radians(rng.normal(0, 15))
                pitch = math.radians(float(np.clip(rng.normal(-20, 10), -45, 10)))
        roll = math.radians(rng.normal(0, 2.0))
        return pose(look_rotation(forward_from_angles(yaw, pitch), roll), p)
    return None


def sample_second(
    scene: SceneRects, T1: np.ndarray, fixation: np.ndarray, rng: np.random.Generator, cfg: CameraConfig
) -> np.ndarray | None:
    lo, hi = cfg.baseline
    for _ in range(50):
        b = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        d = rng.normal(0, 1, 3)
        d[2] *= 0.3
        d /= np.linalg.norm(d)
        p = T1[:3, 3] + b * d
        if not position_ok(scene, p, cfg.wall_margin * 0.7):
            continue
        roll = math.radians(rng.normal(0, 2.0))
        if rng.random() < cfg.fixate_prob:
            target = fixation + rng.normal(0, 0.1, 3)
            fwd = target - p
        else:
            f1 = T1[:3, 2]
            yaw1 = math.atan2(f1[1], f1[0])
            pitch1 = math.asin(float(np.clip(f1[2], -1, 1)))
            u = rng.random()
            # turn: small (high overlap), medium, or large (little to no overlap)
            dyaw = (
                rng.normal(0, 10) if u < 0.45 else (rng.uniform(20, 60) if u < 0.8 else rng.uniform(60, 160))
            )
            dyaw = math.radians(dyaw * (1 if rng.random() < 0.5 else -1) if u >= 0.45 else dyaw)
            pitch = float(np.clip(pitch1 + math.radians(rng.normal(0, 6)), -0.7, 0.45))
            fwd = forward_from_angles(yaw1 + dyaw, pitch)
        return pose(look_rotation(fwd, roll), p)
    return None


def close_up_camera(cfg: CameraConfig) -> CameraConfig:
    """The second camera's settings after a close-up first view: the small close-range baseline, mostly
    fixating the same point."""
    return replace(cfg, baseline=cfg.close_baseline, fixate_prob=0.7, wall_margin=0.15)


def sample_close(scene: SceneRects, rng: np.random.Generator, cfg: CameraConfig) -> np.ndarray | None:
    """A close-up first camera (module doc): aimed at a point of a furniture top from above (elevation
    30-65 deg) or at a vertical surface from the front (within 50 deg of its normal), close_distance away."""
    tops = furniture_tops(scene)
    n = scene.normals
    faces = [i for i in range(len(scene)) if abs(n[i, 2]) < 0.1 and 0.3 < scene.centers[i, 2] < 2.0]
    for _ in range(50):
        on_top = bool(tops) and (not faces or rng.random() < 0.65)
        if not on_top and not faces:
            return None
        i = int(rng.choice(tops if on_top else faces))
        su, sv = rng.uniform(-0.8, 0.8, 2) * scene.half[i]
        target = scene.centers[i] + su * scene.axis_u[i] + sv * scene.axis_v[i]
        if not 0.1 < target[2] < 2.0:
            continue
        d = math.exp(rng.uniform(*np.log(cfg.close_distance)))
        if on_top:
            yaw, elev = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(30, 65))
        else:
            out = n[i] * (1 if rng.random() < 0.5 else -1)  # the side the camera stands on is tried at random
            yaw = math.atan2(out[1], out[0]) + math.radians(rng.uniform(-50, 50))
            elev = math.radians(rng.uniform(-10, 35))
        p = target + d * np.array(
            [math.cos(elev) * math.cos(yaw), math.cos(elev) * math.sin(yaw), math.sin(elev)]
        )
        if not position_ok(scene, p, 0.15):
            continue
        aim = target + rng.normal(0, 0.05, 3)
        return pose(look_rotation(aim - p, math.radians(rng.normal(0, 3.0))), p)
    return None
