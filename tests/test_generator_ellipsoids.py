"""Moment fitting recovers a known ellipsoid; rotations become right-handed unit quaternions."""

import numpy as np

from opd_core.generator import ellipsoids
from opd_core.quaternion import quat_to_matrix_np


def _random_rotations(n, rng):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return quat_to_matrix_np(q)


def test_quaternion_round_trip_including_half_turns():
    rng = np.random.default_rng(0)
    rot = _random_rotations(500, rng)
    half = np.array([np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]), np.eye(3)])
    rot = np.concatenate([rot, half])
    q = ellipsoids.matrices_to_quaternions(rot)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    assert np.allclose(quat_to_matrix_np(q), rot, atol=1e-12)


def test_moments_of_a_sampled_ellipsoid_give_it_back():
    rng = np.random.default_rng(1)
    radii = np.array([3.0, 1.5, 0.5])
    rot = _random_rotations(1, rng)[0]
    u = rng.normal(size=(200_000, 3))
    u *= (rng.random(len(u)) ** (1 / 3) / np.linalg.norm(u, axis=1))[:, None]
    pts = (u * radii) @ rot.T + [1.0, -2.0, 0.5]
    label = np.zeros(len(pts), np.int64)
    centre = pts.mean(axis=0, keepdims=True)
    cov, count = ellipsoids.cell_covariances(pts, label, centre, 0.0)
    assert count[0] == len(pts)
    fit_r, fit_rot = ellipsoids.fit_ellipsoids(cov, max_radius=10.0)
    assert np.allclose(fit_r[0] / ellipsoids.COVER_SCALE, radii, rtol=0.01)
    assert np.isclose(np.linalg.det(fit_rot[0]), 1.0)
    # each fitted axis is parallel to the true one
    assert np.allclose(np.abs(np.sum(fit_rot[0] * rot, axis=0)), 1.0, atol=1e-3)


def test_clamps_and_sheets():
    cov = np.diag([100.0, 1.0, 0.0])[None]
    r, _ = ellipsoids.fit_ellipsoids(cov, max_radius=3.0)
    assert r[0, 0] == 3.0 and np.isclose(r[0, 1], ellipsoids.COVER_SCALE * 5**0.5)
    assert np.isclose(r[0, 2], ellipsoids.MIN_AXIS_RATIO * 3.0)
    r, _ = ellipsoids.fit_ellipsoids(np.diag([1.0, 1.0, 0.0])[None], max_radius=10.0, sheet=True)
    assert np.isclose(r[0, 2], ellipsoids.SHEET_THICKNESS_RATIO * r[0, 0])
    assert np.allclose(ellipsoids.ellipsoid_volumes(np.array([[1.0, 2.0, 3.0]])), 8 * np.pi)
