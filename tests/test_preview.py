"""The ellipsoid preview mesh (opd.generate shows it in Blender) and the quaternion convention."""

from __future__ import annotations

import numpy as np

from opd_core.graph import ParticleGraph
from opd_core.preview import ellipsoid_mesh
from opd_core.quaternion import quat_to_matrix_np


def test_quaternions_follow_mathutils_convention():
    # 90° about z maps x to y, (w, x, y, z) order like mathutils
    r = quat_to_matrix_np(np.array([[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]]))[0]
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_preview_vertices_lie_on_the_rotated_ellipsoids():
    x = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    q = np.array([[1.0, 0.0, 0.0, 0.0], [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]])
    radii = np.array([[1.0, 0.5, 0.25], [1.0, 0.5, 0.25]])
    graph = ParticleGraph(x=x, q=q, radii=radii, m=np.ones(2), nbr_ptr=np.array([0, 1, 2]),
                          nbr_idx=np.array([1, 0]), body=np.zeros(2, np.int64))
    v, f = ellipsoid_mesh(graph, segments=8)
    assert f.min() >= 0 and f.max() < len(v) and f.shape[1] == 3
    per = len(v) // 2
    rot = quat_to_matrix_np(q)
    for i in range(2):
        local = (v[i * per:(i + 1) * per] - x[i]) @ rot[i]  # into the particle frame
        np.testing.assert_allclose(((local / radii[i]) ** 2).sum(1), 1.0, atol=1e-12)
    # the second particle is turned 90° about z: its long axis lies along y
    second = v[per:] - x[1]
    assert np.isclose(np.abs(second[:, 1]).max(), 1.0) and np.isclose(np.abs(second[:, 0]).max(), 0.5)
