"""The two-view stage: poses from matches on synthetic pairs with a known pose, the documented fall-backs,
determinism, and robustness to images without features."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from plana3r_core.data.synthetic import HELDOUT_SEED_BASE
from plana3r_core.metrics import relative_pose_error
from plana3r_core.twoview import SOURCE_MATCHES, SOURCE_NETWORK, SOURCE_ROTATION, estimate_pair
from plana3r_core.twoview.match import match_images
from plana3r_core.twoview.pose import MIN_MATCHES
from plana3r_core.twoview.scale import DepthMap, triangulate

EYE3 = np.eye(3)


def _net_pose(t=(0.05, -0.01, 0.02), yaw_deg: float = 3.0) -> np.ndarray:
    """A stand-in network pose (what the fall-backs must return)."""
    a = math.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    T[:3, 3] = t
    return T


def _gt_depth(p: dict, v: int) -> DepthMap:
    return DepthMap(p["depth"][v], EYE3)


def test_pose_from_synthetic_pairs(synthetic_pairs) -> None:
    """Rotation within 0.5°, direction within 3°, and a metric translation from (here: exact) depth."""
    for p in synthetic_pairs:
        geo = estimate_pair(*p["images"], *p["K"], _net_pose(), _gt_depth(p, 0), _gt_depth(p, 1))
        assert geo.pose_source == SOURCE_MATCHES, geo.reason
        e = relative_pose_error(geo.T_1_from_2, p["T_1_from_2"])
        assert e.rotation_deg < 0.5
        assert e.translation_angle_deg < 3.0
        baseline = np.linalg.norm(p["T_1_from_2"][:3, 3])
        assert e.translation_m < 0.05 * baseline  # the scale from the true depth is the true baseline
        assert geo.scale_confidence > 0.5 and geo.scale_points >= 2 * 20
        assert geo.inliers >= 20 and geo.matches >= geo.inliers
        assert set(geo.timings_ms) == {"match", "pose", "scale"}
        # the triangulated metric points agree with the true depth of view 1 at their pixels
        z = _gt_depth(p, 0).sample(geo.pixels_1)
        assert np.median(np.abs(geo.points_1[:, 2] / z - 1)) < 0.03


def test_scale_follows_the_network_depth(synthetic_pairs) -> None:
    """A network whose depth is 0.6x the truth gives a 0.6x translation (scene and pose stay consistent)."""
    p = synthetic_pairs[0]
    d = [DepthMap(0.6 * p["depth"][v], EYE3) for v in range(2)]
    geo = estimate_pair(*p["images"], *p["K"], _net_pose(), *d)
    assert geo.pose_source == SOURCE_MATCHES
    ratio = np.linalg.norm(geo.T_1_from_2[:3, 3]) / np.linalg.norm(p["T_1_from_2"][:3, 3])
    assert ratio == pytest.approx(0.6, rel=0.05)


def test_same_image_twice_keeps_the_network_translation(synthetic_pairs) -> None:
    """Zero parallax is the textbook rotation-only case: COLMAP's two-view geometry calls it panoramic, the
    rotation comes from the matches (none) and the translation from the network (docs/twoview.md)."""
    im, K = synthetic_pairs[0]["images"][0], synthetic_pairs[0]["K"][0]
    T_net = _net_pose()
    geo = estimate_pair(im, im.copy(), K, K, T_net, None, None)
    assert geo.pose_source == SOURCE_ROTATION, geo.reason
    assert geo.reason.startswith("panoramic") and "parallax 0.00 px" in geo.reason, geo.reason
    assert geo.inliers == geo.matches > 100  # every match is the same keypoint: all are inliers
    np.testing.assert_array_equal(geo.T_1_from_2[:3, 3], T_net[:3, 3])  # translation: the network's
    assert relative_pose_error(geo.T_1_from_2, np.eye(4)).rotation_deg < 0.01  # the matches say: no rotation


@pytest.mark.parametrize("seed", [HELDOUT_SEED_BASE + 104, HELDOUT_SEED_BASE + 106])
def test_synthetic_room_pose_is_recovered_to_a_fifth_of_a_degree(seed) -> None:
    """A rendered synthetic room (640x480, known pose): COLMAP's relative pose on the SIFT matches gets the
    rotation within 0.2° and the translation direction within 1°."""
    from plana3r_core.data.cameras import CameraConfig
    from plana3r_core.data.synthetic import SyntheticConfig, generate_pair

    p = generate_pair(seed, SyntheticConfig(camera=CameraConfig(width=640, height=480)))
    images = [(p["rgb"][v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for v in range(2)]
    K = [p["K"][v].double().numpy() for v in range(2)]
    geo = estimate_pair(*images, *K, _net_pose(), None, None)
    assert geo.pose_source == SOURCE_MATCHES, geo.reason
    assert geo.inliers >= 500
    e = relative_pose_error(geo.T_1_from_2, p["T_1_from_2"].double().numpy())
    assert e.rotation_deg < 0.2
    assert e.translation_angle_deg < 1.0


def test_pure_rotation_takes_the_rotation_from_the_matches(synthetic_pairs) -> None:
    """Image 2 = image 1 seen by a camera rotated by 4° (exact homography K R K^-1): rotation-only."""
    im, K = synthetic_pairs[1]["images"][0], synthetic_pairs[1]["K"][0]
    a = math.radians(4.0)
    R_2_from_1 = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    H = K @ R_2_from_1 @ np.linalg.inv(K)
    im2 = cv2.warpPerspective(im, H, (im.shape[1], im.shape[0]), flags=cv2.INTER_LINEAR)
    T_net = _net_pose()
    geo = estimate_pair(im, im2, K, K, T_net, None, None)
    assert geo.pose_source == SOURCE_ROTATION, geo.reason
    T_gt = np.eye(4)
    T_gt[:3, :3] = R_2_from_1.T
    assert relative_pose_error(geo.T_1_from_2, T_gt).rotation_deg < 0.5
    np.testing.assert_array_equal(geo.T_1_from_2[:3, 3], T_net[:3, 3])
    assert geo.scale is None and geo.points_1 is None


@pytest.mark.parametrize(
    "images",
    [
        [np.full((240, 320, 3), 128, np.uint8)] * 2,  # textureless
        [np.zeros((240, 320, 3), np.uint8), np.full((240, 320, 3), 255, np.uint8)],
        [np.zeros((7, 5, 3), np.uint8)] * 2,  # smaller than any SIFT octave
        [np.tile(np.linspace(0, 255, 320, dtype=np.uint8)[None, :, None], (240, 1, 3))] * 2,  # a gradient
    ],
    ids=["grey", "black-white", "tiny", "gradient"],
)
def test_featureless_pairs_fall_back_to_the_network(images) -> None:
    h, w = images[0].shape[:2]
    K = np.array([[w, 0, (w - 1) / 2], [0, w, (h - 1) / 2], [0, 0, 1.0]])
    T_net = _net_pose()
    geo = estimate_pair(images[0], images[1], K, K, T_net, None, None)
    assert geo.pose_source == SOURCE_NETWORK
    assert geo.matches < MIN_MATCHES and geo.inliers == 0
    np.testing.assert_array_equal(geo.T_1_from_2, T_net)
    assert geo.summary()["pose_source"] == "network" and "too few" in geo.reason


def test_network_mode_skips_matching(synthetic_pairs) -> None:
    p = synthetic_pairs[0]
    T_net = _net_pose()
    geo = estimate_pair(*p["images"], *p["K"], T_net, None, None, mode="network")
    assert geo.pose_source == SOURCE_NETWORK and geo.matches == 0 and not geo.timings_ms
    np.testing.assert_array_equal(geo.T_1_from_2, T_net)
    with pytest.raises(ValueError, match="pose mode"):
        estimate_pair(*p["images"], *p["K"], T_net, None, None, mode="sift")


def test_deterministic(synthetic_pairs) -> None:
    p = synthetic_pairs[1]
    runs = [
        estimate_pair(*p["images"], *p["K"], _net_pose(), _gt_depth(p, 0), _gt_depth(p, 1)) for _ in range(3)
    ]
    for g in runs[1:]:
        np.testing.assert_array_equal(g.T_1_from_2, runs[0].T_1_from_2)
        assert g.summary() == runs[0].summary()
        np.testing.assert_array_equal(g.points_1, runs[0].points_1)


def test_matches_are_in_uploaded_pixels(synthetic_pairs) -> None:
    """Downscaling for SIFT maps keypoints back to the uploaded grid: an image and its 4x enlargement
    (1280x960, detected at 640x480) match at four times the coordinates (pixel centres mapped exactly)."""
    im = synthetic_pairs[0]["images"][0]
    big = cv2.resize(im, (im.shape[1] * 4, im.shape[0] * 4), interpolation=cv2.INTER_CUBIC)  # 1280x960
    m = match_images(big, im)
    assert len(m) > 50
    pred = (m.p2 + 0.5) * 4 - 0.5
    assert np.median(np.linalg.norm(pred - m.p1, axis=1)) < 2.0
    assert m.keypoints[0] > len(m) and m.keypoints[1] > len(m)


def _uses_per_keypoint(matched: np.ndarray, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per distinct matched position: how often the matches use it, and how many keypoints sit there (SIFT
    puts several keypoints, one per orientation, at one position)."""
    pos, uses = np.unique(matched, axis=0, return_counts=True)
    there = np.array([(keypoints == q).all(axis=1).sum() for q in pos])
    return uses, there


def test_matches_are_mutual_best_and_use_each_keypoint_once(synthetic_pairs) -> None:
    """Every match (i, j) is i's best (ratio-tested) neighbour in image 2 AND j's best in image 1, recomputed
    here by brute force from the matcher's own keypoints and descriptors; no keypoint serves two matches."""
    from plana3r_core.twoview.match import MATCH_LONG_SIDE, MAX_KEYPOINTS, RATIO, _detect

    im1, im2 = synthetic_pairs[0]["images"]
    m = match_images(im1, im2)
    assert len(m) > 50
    (k1, d1), (k2, d2) = (_detect(im, MATCH_LONG_SIDE, MAX_KEYPOINTS) for im in (im1, im2))
    d1, d2 = d1.astype(np.float64), d2.astype(np.float64)
    D = np.sqrt(np.maximum((d1**2).sum(1)[:, None] + (d2**2).sum(1)[None] - 2 * d1 @ d2.T, 0))
    best12, best21 = D.argmin(1), D.argmin(0)
    second = np.sort(D, axis=1)[:, 1]
    for a, b in zip(m.p1, m.p2, strict=True):
        I, J = np.flatnonzero((k1 == a).all(1)), np.flatnonzero((k2 == b).all(1))
        assert len(I) and len(J), "a match that is not a keypoint"
        ok = [(i, j) for i in I for j in J if best12[i] == j and best21[j] == i
              and D[i, j] < RATIO * second[i]]  # fmt: skip
        assert ok, f"match {a} <-> {b} is not a mutual ratio-tested best match"
    for matched, keypoints in ((m.p1, k1), (m.p2, k2)):
        uses, there = _uses_per_keypoint(matched, keypoints)
        assert (uses <= there).all(), "a keypoint is used by two matches"
    # the mutual check removes something here: one-way best matches that are not mutual exist
    one_way = sum(best21[best12[i]] != i for i in range(len(k1)) if D[i, best12[i]] < RATIO * second[i])
    assert one_way > 0


def test_triangulation_is_exact_on_noise_free_rays() -> None:
    rng = np.random.default_rng(0)
    X = rng.uniform([-1, -1, 2], [1, 1, 5], (50, 3))
    a = 0.1
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    t = np.array([-0.8, 0.1, 0.2])
    t /= np.linalg.norm(t)
    X2 = X @ R.T + t
    X1, z1, z2, ang = triangulate(R, t, X / X[:, 2:], X2 / X2[:, 2:])
    np.testing.assert_allclose(X1, X, atol=1e-9)
    np.testing.assert_allclose(z2, X2[:, 2], atol=1e-9)
    assert (ang > 0).all()


def test_pure_rotation_with_depth_cuts_the_network_translation(synthetic_pairs) -> None:
    """The camera only turned: with the depth known, the network's 5.5 cm of motion would show as parallax
    the photos do not have, so it is cut (twoview.scale.parallax_length)."""
    p = synthetic_pairs[1]
    im, K = p["images"][0], p["K"][0]
    a = math.radians(4.0)
    R_2_from_1 = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    im2 = cv2.warpPerspective(im, K @ R_2_from_1 @ np.linalg.inv(K), (im.shape[1], im.shape[0]))
    T_net = _net_pose()
    d = _gt_depth(p, 0)
    geo = estimate_pair(im, im2, K, K, T_net, d, d)
    assert geo.pose_source == SOURCE_ROTATION, geo.reason
    assert np.linalg.norm(geo.T_1_from_2[:3, 3]) < 0.2 * np.linalg.norm(T_net[:3, 3])
    assert "parallax" in geo.reason


def test_parallax_length_keeps_a_translation_the_photos_show() -> None:
    """Points 2-4 m away seen from two cameras 10 cm apart: the network's translation (the true one, or twice
    it) is kept, or halved to the parallax the photos show; a camera that did not move cuts it to ~0."""
    from plana3r_core.twoview.scale import parallax_length

    rng = np.random.default_rng(0)
    X1 = np.c_[rng.uniform(-1, 1, (200, 2)), rng.uniform(2, 4, 200)]
    c2 = np.array([0.1, 0.0, 0.02])
    x1 = X1 / X1[:, 2:3]
    X2 = X1 - c2  # camera 2: same orientation, centre c2
    x2 = X2 / X2[:, 2:3]
    z = X1[:, 2]
    assert parallax_length(EYE3, x1, x2, z, c2) == pytest.approx(1.0, abs=1e-9)
    assert parallax_length(EYE3, x1, x2, z, 2 * c2) == pytest.approx(0.5, rel=0.05)
    assert parallax_length(EYE3, x1, x1, z, c2) == pytest.approx(0.0, abs=1e-6)
    assert parallax_length(EYE3, x1[:5], x2[:5], z[:5], c2) is None  # too few points with depth
