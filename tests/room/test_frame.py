"""The z-up world frame built from gravity (room.frame): a tilted camera above a known floor."""

import numpy as np

from plana3r_core.room.frame import CAMERA_UP, Gravity, z_up_frame


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def test_tilted_camera_floor_points_land_at_z_zero_and_walls_on_the_axes():
    # world (z-up) -> camera: a camera 1.4 m above the floor, pitched down 20 degrees
    R_cam_from_world = _rot_x(-90 - 20)  # camera z looks along world y, tilted down
    C = np.array([0.3, -0.2, 1.4])  # camera centre in the world
    up_cam = R_cam_from_world @ np.array([0.0, 0.0, 1.0])
    wall_x_cam = R_cam_from_world @ np.array([1.0, 0.0, 0.0])
    T = z_up_frame(up_cam, wall_x_cam[None], floor_height_m=1.4)
    floor_world = np.array([[1.0, 2.0, 0.0], [-0.5, 3.0, 0.0], [2.0, 1.0, 0.0]])
    floor_cam = (floor_world - C) @ R_cam_from_world.T
    out = floor_cam @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(out[:, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(T[:3, :3] @ wall_x_cam, [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) > 0.999


def test_upright_fallback_is_the_camera_minus_y_and_says_why():
    g = Gravity.upright("no lines")
    np.testing.assert_array_equal(g.up, CAMERA_UP)
    assert g.source == "none" and g.confidence == 0.0 and g.reason == "no lines"
    T = g.T_world_from_1
    np.testing.assert_allclose(T[:3, :3] @ np.array([0.0, -1.0, 0.0]), [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], 0.0)
