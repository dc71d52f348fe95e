"""Property-based: random meshes and settings into the generator, random graphs and settings
into the solver step. The outcome is a valid result or an OPDError — never another exception,
never NaN in a result."""

from __future__ import annotations

import warnings

import numpy as np
from hypothesis import HealthCheck, example, given, settings, strategies as st
from solver_graphs import graph_from_points, random_rotations

from opd_core.errors import OPDError
from opd_core.graph import ParticleGraph

finite_or_not = st.one_of(
    st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -1.0, float("nan"), float("inf"), 1e-12, 1e12]),
)
maybe_param = st.one_of(st.none(), finite_or_not, st.integers(-5, 3000), st.sampled_from(["a", True]))


@st.composite
def meshes(draw):
    n = draw(st.integers(0, 40))
    scale = 10.0 ** draw(st.integers(-3, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    kind = draw(st.sampled_from(["hull", "random", "soup", "flat"]))
    pts = rng.normal(size=(n, 3)) * scale
    if kind == "flat" and n:
        pts[:, 2] = 0.0
    if draw(st.booleans()) and n:
        pts[rng.integers(n)] = draw(st.sampled_from([np.nan, np.inf, 0.0]))
    if kind == "hull" and n >= 4 and np.all(np.isfinite(pts)):
        try:
            from scipy.spatial import ConvexHull

            faces = ConvexHull(pts).simplices
        except Exception:  # degenerate point sets (coplanar, coincident)
            faces = np.zeros((0, 3), np.int64)
    elif kind == "soup":
        m = n // 3
        pts = pts[: 3 * m]
        faces = np.arange(3 * m).reshape(m, 3)
    else:
        f = draw(st.integers(0, 30))
        faces = rng.integers(0, max(n, 1), size=(f, 3)) if n else np.zeros((0, 3), np.int64)
    return pts, faces


# derandomized: the suite gives the same answer on every run (the examples are still varied);
# failures found by random runs stay as explicit examples
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(mesh=meshes(), max_radius=maybe_param, candidates=maybe_param, dist=maybe_param,
       neighbours=maybe_param, density=maybe_param)
@example(  # a max_radius whose cube underflows to 0 (it divided by zero)
    mesh=(np.array([[0.12573022, -0.13210486, 0.64042265], [0.10490012, -0.53566937, 0.36159505],
                    [1.30400005, 0.94708096, -0.70373524], [-1.26542147, -0.62327446, 0.04132598]]),
          np.array([[0, 2, 3], [1, 2, 3], [1, 0, 3], [1, 0, 2]], dtype=np.int32)),
    max_radius=4.737697846371443e-154, candidates=None, dist=None, neighbours=None, density=None,
)
def test_generator_gives_a_graph_or_an_opderror(mesh, max_radius, candidates, dist, neighbours, density):
    from opd_core.generator import GeneratorSettings, generate_graph

    vertices, faces = mesh
    try:
        gs = GeneratorSettings(
            max_radius=max_radius, num_candidate_centers=candidates, max_distance_neighbors=dist,
            max_num_neighbors=neighbours, density=1000.0 if density is None else density,
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = generate_graph(vertices, faces, gs)
    except OPDError as exc:
        assert str(exc)  # a message, not an empty error
        return
    assert isinstance(graph, ParticleGraph)
    graph.validate()  # shapes, finiteness, unit quaternions, symmetry
    assert np.all(np.isfinite(graph.x))


@st.composite
def small_graphs(draw):
    n = draw(st.integers(1, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    spacing = 10.0 ** draw(st.integers(-2, 1))
    pts = rng.uniform(0, 3 * spacing, size=(n, 3)) + [0, 0, 2 * spacing]
    if draw(st.booleans()) and n > 1:
        pts[1] = pts[0]  # coincident centres
    aspect = rng.uniform(0.01, 1.0, size=(n, 3))
    return graph_from_points(pts, spacing / 2, radii=aspect * spacing / 2, q=random_rotations(n, 1), reach=2.0)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(graph=small_graphs(), stiffness=finite_or_not, damping=finite_or_not, bounce=finite_or_not,
       substeps=st.integers(-1, 8), iterations=st.integers(0, 4), fps=finite_or_not,
       ground=st.booleans(), speed=st.floats(-60, 60))
def test_step_gives_finite_state_or_an_opderror(graph, stiffness, damping, bounce, substeps, iterations,
                                                fps, ground, speed):
    from opd_core.solver import Ground, Material, Model, SolverSettings, Simulator, State

    try:
        material = Material(stiffness=stiffness, damping=damping, bounce=bounce)
        settings_ = SolverSettings(fps=fps, substeps=substeps, iterations=iterations)
        model = Model.build([graph], [material], settings_, ground=Ground() if ground else None)
        state = State.rest(model, velocity=[[speed, 0.0, -abs(speed)]])
        sim = Simulator(model, settings_)
        for frame in range(1, 4):
            sim.step(state, frame)
    except OPDError as exc:
        assert str(exc)
        return
    for arr in (state.x, state.v, state.q, state.omega):
        assert np.all(np.isfinite(arr))
    assert np.allclose(np.linalg.norm(state.q, axis=1), 1.0, atol=1e-9)
