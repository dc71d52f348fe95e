"""``python -m opd_core bench-step GRAPH.npz``: drop a graph 0.5 m onto the ground and time the step.

Prints one JSON object: ``n_particles``, ``steps``, ``seconds_per_step`` (median of the per-step
times after the first, i.e. steady state), ``pci_per_second`` (particle-cluster-iterations:
particles × substeps × iterations per second), ``compile_seconds`` (JIT or cache load of the
stages used), ``rms_neighbor_change`` (RMS of (d − d₀)/d₀ over the graph's edges at the end),
``min_support_z`` (lowest point of any ellipsoid at the end; ≈ 0 when resting on the ground),
``finite``, plus the settings and the stage list it ran (``stages``). Exit status 3 if the stability guard fired (the JSON
is still printed, with ``finite`` false).
"""

from __future__ import annotations

HELP = "time the solver step on a graph dropped 0.5 m onto the ground; prints one JSON object"


def add_arguments(parser) -> None:
    parser.add_argument("graph", help="ParticleGraph .npz file (from `generate`)")
    parser.add_argument("--steps", type=int, default=300, help="steps to run (default 300)")
    parser.add_argument("--dt", type=float, default=0.00333, help="step length in s (default 0.00333)")
    parser.add_argument("--substeps", type=int, default=1, help="substeps per step (default 1)")
    parser.add_argument("--iterations", type=int, default=1, help="iterations per substep (default 1)")
    parser.add_argument("--stiffness", type=float, default=1.0, help="material stiffness in [0, 1] (default 1)")
    parser.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    parser.add_argument("--self-collision", choices=("on", "off"), default="off",
                        help="contacts within the body (default off, like the peer implementations)")


def neighbor_change(x, edges, rest_length) -> float:
    import numpy as np

    d = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
    return float(np.sqrt(np.mean(((d - rest_length) / rest_length) ** 2))) if len(d) else 0.0


def support_z(x, q, radii):
    """Lowest z of each ellipsoid: centre z − √(ẑᵀ R D² Rᵀ ẑ)."""
    import numpy as np

    from ..quaternion import quat_to_matrix_np

    r = quat_to_matrix_np(q)
    return x[:, 2] - np.sqrt(np.einsum("nj,nj->n", r[:, 2, :] ** 2, radii**2))


def run_bench(graph, steps=300, dt=0.00333, substeps=1, iterations=1, stiffness=1.0, threads=None,
              self_collision=False):
    """The measurement behind the command; returns the JSON-able dict."""
    import time

    import numba
    import numpy as np

    from .. import validate as V
    from ..errors import StabilityError
    from ..graph import ParticleGraph
    from ..solver import Ground, Material, Model, Simulator, SolverSettings, State

    steps = V.positive_int("--steps", steps)
    dt = V.positive("--dt", dt, "s")
    if threads is not None:
        threads = V.positive_int("--threads", threads)
        if threads > numba.config.NUMBA_NUM_THREADS:
            from ..errors import InputError

            raise InputError(f"--threads {threads} exceeds NUMBA_NUM_THREADS = "
                             f"{numba.config.NUMBA_NUM_THREADS}; set NUMBA_NUM_THREADS first")
        numba.set_num_threads(threads)
    settings = SolverSettings(fps=1.0 / dt, substeps=substeps, iterations=iterations)
    lift = 0.5 - float(support_z(graph.x, graph.q, graph.radii).min())
    dropped = ParticleGraph(graph.x + [0.0, 0.0, lift], graph.q, graph.radii, graph.m,
                            graph.nbr_ptr, graph.nbr_idx, graph.body, graph.meta, graph.normal)
    model = Model.build([dropped], Material(stiffness=stiffness, self_collision=self_collision),
                        settings, ground=Ground(0.0))
    sim = Simulator(model, settings)
    compile_seconds = sim.compile()
    state = State.rest(model)
    edges = dropped.edges()
    rest = np.linalg.norm(dropped.x[edges[:, 0]] - dropped.x[edges[:, 1]], axis=1)
    times = []
    finite = True
    for frame in range(steps):
        t0 = time.perf_counter()
        try:
            sim.step(state, frame)
        except StabilityError:
            finite = False
            break
        times.append(time.perf_counter() - t0)
    per_step = float(np.median(times[1:] if len(times) > 1 else times)) if times else float("nan")
    n = model.particle_count
    return {
        "n_particles": n,
        "steps": len(times),
        "dt": dt,
        "substeps": substeps,
        "iterations": iterations,
        "stiffness": stiffness,
        "self_collision": self_collision,
        "threads": numba.get_num_threads(),
        "seconds_per_step": per_step,
        "pci_per_second": n * substeps * iterations / per_step if times else 0.0,
        "compile_seconds": compile_seconds,
        "rms_neighbor_change": neighbor_change(state.x, edges, rest),
        "min_support_z": float(support_z(state.x, state.q, dropped.radii).min()),
        "finite": bool(finite and np.all(np.isfinite(state.x))),
        "stages": sim.stage_names(),
    }


def run(args) -> int:
    import json

    from ..graph import ParticleGraph

    graph = ParticleGraph.load(args.graph)
    out = run_bench(graph, args.steps, args.dt, args.substeps, args.iterations, args.stiffness,
                    args.threads, self_collision=args.self_collision == "on")
    print(json.dumps(out))
    return 0 if out["finite"] else 3
