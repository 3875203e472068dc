"""The shared focal length from the matches (twoview/focal.py): synthetic correspondences of a room with a
known K and pose, so the truth is exact; the prior (1.2 x the long side) is far from it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from plana3r_core.twoview.focal import estimate_focal
from plana3r_core.twoview.match import Matches

W, H = 640, 480
CENTRE = ((W - 1) / 2, (H - 1) / 2)
PRIOR = 1.2 * W


def _rot(axis, deg: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def _matches(f: float, R: np.ndarray, t: np.ndarray, n: int = 800, noise: float = 0.5, seed: int = 0
             ) -> Matches:  # fmt: skip
    """Points of a room (2-6 m in front of camera 1) seen by K(f) in both cameras (x2 = R x1 + t), 0.5 px
    noise, and 20 % of the matches replaced by random pixels."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(2, 6, n)]
    K = np.array([[f, 0, CENTRE[0]], [0, f, CENTRE[1]], [0, 0, 1]])

    def project(P):
        u = P @ K.T
        return u[:, :2] / u[:, 2:]

    X2 = X @ R.T + t
    u1, u2 = project(X), project(X2)
    ok = np.all((u1 >= 0) & (u1 < [W, H]) & (u2 >= 0) & (u2 < [W, H]), axis=1) & (X2[:, 2] > 0.1)
    u1 = u1[ok] + rng.normal(0, noise, (ok.sum(), 2))
    u2 = u2[ok] + rng.normal(0, noise, (ok.sum(), 2))
    k = len(u1) // 5
    u2[:k] = rng.uniform([0, 0], [W, H], (k, 2))
    return Matches(u1, u2, (len(u1), len(u1)))


GENERAL = (_rot([0.2, 1, 0.1], 12), np.array([0.4, 0.05, 0.1]))


@pytest.mark.parametrize("f_true", [420.0, 525.0, 1100.0])
def test_focal_within_a_few_percent_where_the_prior_is_far_off(f_true: float) -> None:
    est = estimate_focal([_matches(f_true, *GENERAL)], (W, H), CENTRE)
    assert est.reliable, est.reason
    assert abs(est.focal_px / f_true - 1) < 0.04, (est.focal_px, f_true)
    assert abs(PRIOR / f_true - 1) > 0.15  # the prior alone would be far off (768 px)
    assert est.log_sd < 0.05 and est.inliers > 50
    assert est.summary(PRIOR)["used"] is True and est.summary(PRIOR)["prior_focal_px"] == PRIOR


def test_two_pairs_share_one_focal() -> None:
    m01 = _matches(500.0, *GENERAL, seed=1)
    m12 = _matches(500.0, _rot([1, 0.3, 0], 8), np.array([-0.1, 0.3, 0.2]), seed=2)
    est = estimate_focal([m01, m12], (W, H), CENTRE)
    assert est.reliable and est.pairs == 2 and abs(est.focal_px / 500.0 - 1) < 0.03


@pytest.mark.parametrize("f_true", [420.0, 900.0])
def test_pure_rotation_gives_the_focal_of_the_rotating_camera(f_true: float) -> None:
    """A camera that only turned: the essential matrix does not determine f, the homography K R K⁻¹ does."""
    m = _matches(f_true, GENERAL[0], np.zeros(3))
    est = estimate_focal([m], (W, H), CENTRE)
    assert est.reliable and "turned" in est.reason, est.reason
    assert abs(est.focal_px / f_true - 1) < 0.03, (est.focal_px, f_true)


def test_rotation_with_a_small_translation_is_still_a_rotation() -> None:
    """2 cm of translation at 2-6 m: the rotation-only model explains the matches within the noise."""
    est = estimate_focal([_matches(420.0, GENERAL[0], np.array([0.02, 0.0, 0.0]))], (W, H), CENTRE)
    assert est.reliable and "turned" in est.reason and abs(est.focal_px / 420.0 - 1) < 0.04, est


def test_turn_about_the_optical_axis_keeps_the_prior() -> None:
    """A roll about the optical axis is the same image rotation for every f: f is not determined."""
    est = estimate_focal([_matches(500.0, _rot([0, 0, 1], 10), np.zeros(3))], (W, H), CENTRE)
    assert not est.reliable and "turned" in est.reason, est.reason


def _wall(f: float, t: np.ndarray, seed: int = 0) -> Matches:
    """Matches on one fronto-parallel wall 3 m away, the camera moved by t without turning (0.5 px noise)."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-2.5, 2.5, 800), rng.uniform(-2, 2, 800), np.full(800, 3.0)]
    K = np.array([[f, 0, CENTRE[0]], [0, f, CENTRE[1]], [0, 0, 1]])
    u1, u2 = (P @ K.T for P in (X, X + t))
    u1, u2 = u1[:, :2] / u1[:, 2:], u2[:, :2] / u2[:, 2:]
    ok = np.all((u1 >= 0) & (u1 < [W, H]) & (u2 >= 0) & (u2 < [W, H]), axis=1)
    return Matches(u1[ok] + rng.normal(0, 0.5, (ok.sum(), 2)), u2[ok] + rng.normal(0, 0.5, (ok.sum(), 2)),
                   (int(ok.sum()), int(ok.sum())))  # fmt: skip


def test_one_plane_is_not_taken_for_a_rotation() -> None:
    """A wall seen from two places (the camera moved sideways without turning): its homography is an image
    shift, which a rotation-only model can only fit with an infinite focal length: refused."""
    est = estimate_focal([_wall(500.0, np.array([0.3, 0.0, 0.0]))], (W, H), CENTRE)
    assert not est.reliable and "turned" in est.reason and "bound" in est.reason, est.reason


@pytest.mark.parametrize("prior", [PRIOR, 480.0])
def test_pure_translation_stays_at_the_prior(prior: float) -> None:
    """No rotation: F = [e]x whatever f is, the profile is flat and the prior decides (step 4)."""
    est = estimate_focal([_matches(500.0, np.eye(3), np.array([0.3, 0.0, 0.0]))], (W, H), CENTRE, prior)
    assert "prior" in est.reason and abs(est.focal_px / prior - 1) < 0.05, est.reason


def test_weak_evidence_moves_the_prior_toward_the_truth() -> None:
    """Forward motion with a 2° turn: the matches alone do not determine f, but they pull the prior (54 %
    off) toward the true 500 px."""
    est = estimate_focal([_matches(500.0, _rot([0, 1, 0], 2), np.array([0.0, 0.0, 0.3]))], (W, H), CENTRE)
    assert est.reliable and "prior" in est.reason, est.reason
    assert abs(np.log(est.focal_px / 500.0)) < 0.7 * abs(np.log(PRIOR / 500.0)), est.focal_px


def test_too_few_matches_keep_the_prior() -> None:
    m = _matches(500.0, *GENERAL, n=40, noise=0.3)
    assert len(m) < 40
    est = estimate_focal([m], (W, H), CENTRE)
    assert not est.reliable and est.reason.startswith("too few matches")
    assert est.focal_px is None and est.summary(PRIOR)["used"] is False
