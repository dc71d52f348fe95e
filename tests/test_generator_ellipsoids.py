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


def _support(radii, rot, n):
    shape = rot @ np.diag(radii**2) @ rot.T
    return float(np.sqrt(n @ shape @ n))


def test_tangent_to_surface_flattens_onto_the_plane_and_keeps_the_inside():
    rng = np.random.default_rng(2)
    rot = _random_rotations(1, rng)
    radii = np.array([[1.0, 0.8, 0.6]])
    x = np.array([[0.3, -0.2, 0.1]])
    n = np.array([0.0, 0.0, 1.0])
    reach = _support(radii[0], rot[0], n)
    # three points of the plane z = x_z + 0.5·reach (one of them with its normal flipped)
    points = np.array([[0.3, -0.2, 0.1 + 0.5 * reach], [0.5, 0.0, 0.1 + 0.5 * reach], [0.0, 0.1, 0.1 + 0.5 * reach]])
    normals = np.array([n, n, -n])
    owner = np.zeros(3, np.int64)
    x2, r2, rot2 = ellipsoids.tangent_to_surface(x, radii, rot, points, normals, owner)
    top = x2[0] @ n + _support(r2[0], rot2[0], n)
    bottom = x2[0] @ n - _support(r2[0], rot2[0], n)
    assert np.isclose(top, points[0, 2], atol=1e-12)           # touches the plane
    assert np.isclose(bottom, x[0] @ n - reach, atol=1e-12)    # keeps its inner extreme
    assert np.isclose(np.linalg.det(rot2[0]), 1.0) and np.all(np.diff(r2[0]) <= 0)
    # across the normal it keeps its width: the extent along x and y is unchanged
    for d in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0])):
        flat = d - (d @ n) * n
        assert _support(r2[0], rot2[0], flat) <= _support(radii[0], rot[0], flat) + 1e-12
    # one short of the plane grows out to it from its inner extreme, by at most MAX_GROWTH
    for lift, want in ((1.2, 1.2), (10.0, ellipsoids.MAX_GROWTH)):
        plane = points.copy()
        plane[:, 2] = x[0, 2] + lift * reach
        x3, r3, rot3 = ellipsoids.tangent_to_surface(x, radii, rot, plane, normals, owner)
        assert np.isclose(x3[0] @ n + _support(r3[0], rot3[0], n), x[0, 2] + want * reach, atol=1e-12)
        assert np.isclose(x3[0] @ n - _support(r3[0], rot3[0], n), x[0, 2] - reach, atol=1e-12)
    # a particle that owns no surface point is left exactly as it was
    x4, r4, rot4 = ellipsoids.tangent_to_surface(np.vstack([x, x + 5.0]), np.vstack([radii, radii]),
                                                 np.vstack([rot, rot]), points, normals, owner)
    assert np.array_equal(x4[1], x[0] + 5.0) and np.array_equal(r4[1], radii[0]) and np.array_equal(rot4[1], rot[0])


def test_face_normals_only_where_the_patch_is_flat():
    x = np.zeros((3, 3))
    up = np.array([0.0, 0.0, 1.0])
    side = np.array([1.0, 0.0, 0.0])
    points = np.array([[0, 0, 1.0], [0.1, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 0, 1.0]])
    normals = np.array([up, -up, up, side, up])  # (either sign: turned away from the centre)
    owner = np.array([0, 0, 1, 1, 2])
    got = ellipsoids.face_normals(x, points, normals, owner)
    assert np.allclose(got[0], up) and np.allclose(got[2], up)
    assert np.all(got[1] == 0.0)  # an edge: two faces 90° apart
