"""The solver's structure: the stage list a scene builds, and rules its kernels must keep."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import solver_graphs as G

from opd_core.solver import Collider, ForceField, Ground, Material, Model, Simulator, SolverSettings

SOLVER = Path(__file__).resolve().parents[1] / "opd_core" / "solver"


def _kernels(decorator: str):
    for path in sorted(SOLVER.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef) and any(
                    isinstance(d, ast.Name) and d.id == decorator for d in node.decorator_list):
                yield path.name, node


def test_parallel_kernels_bind_record_fields_before_writing_them():
    """numba 0.68 loses writes that a ``prange`` loop makes through a named tuple's field
    (``rows.lam[i] = ...``) or through names unpacked from one (``lam, near = rows``, also
    ``a, b = rows.lam, rows.near``): numba issues #5872 and #7135. Every parallel kernel binds
    each field to a name of its own first (``lam = rows.lam``)."""
    bad = []
    for name, fn in _kernels("parallel_kernel"):
        for node in ast.walk(fn):
            if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Tuple):
                value = node.value
                if isinstance(value, ast.Name) or (isinstance(value, ast.Tuple) and any(
                        isinstance(e, ast.Attribute) for e in value.elts)):
                    bad.append(f"{name}:{fn.name}:{node.lineno} unpacks a record")
            if isinstance(node, (ast.Assign, ast.AugAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                for t in targets:
                    if isinstance(t, ast.Subscript) and isinstance(t.value, ast.Attribute):
                        bad.append(f"{name}:{fn.name}:{node.lineno} writes through a field")
    assert not bad, bad


def test_no_kernel_takes_more_than_about_twenty_arguments():
    """Kernels take records (opd_core.solver.records) instead of splatted tables."""
    wide = [f"{name}:{fn.name} ({len(fn.args.args)})"
            for decorator in ("kernel", "parallel_kernel", "checked_kernel")
            for name, fn in _kernels(decorator) if len(fn.args.args) > 21]
    assert not wide, wide


def _names(graphs, materials, **kw):
    s = SolverSettings(substeps=2)
    return Simulator(Model.build(graphs, materials, s, **kw), s).stage_names()


def test_a_scene_builds_only_the_stages_it_needs_in_the_method_order():
    rigid, soft = Material(stiffness=1.0), Material(stiffness=0.3, damping=0.0)
    box = G.box(2, 2, 2, 0.1, (0.0, 0.0, 1.0))
    other = G.box(2, 2, 2, 0.1, (0.0, 0.0, 1.5))
    assert _names([box], [rigid]) == ["rigid_fit", "rigid_poses"]
    # soft at damping 0: the goal springs are still damped (ζ₀), no self contacts in a
    # 2 × 2 × 2 box (every pair excluded at rest) but the search runs
    assert _names([box], [Material(stiffness=0.3, self_collision=False)]) == [
        "soft_shape_matching", "damping"]
    assert _names([box], [rigid], ground=Ground()) == [
        "plane_contacts(ground, friction)", "rigid_fit", "rigid_body_contacts", "rigid_poses"]
    frictionless = Ground(static_friction=0.0, dynamic_friction=0.0)
    plate = Collider(np.array([[-1.0, -1, 0.5], [1, -1, 0.5], [0, 1, 0.5]]), [[0, 1, 2]],
                     static_friction=0.0, dynamic_friction=0.0)
    slick = Material(stiffness=0.3, static_friction=0.0, dynamic_friction=0.0)
    slick_rigid = Material(stiffness=1.0, static_friction=0.0, dynamic_friction=0.0)
    assert _names([box, other], [slick, slick_rigid], ground=frictionless, colliders=[plate]) == [
        "pair_search", "soft_shape_matching", "plane_contacts(ground, colliders)",
        "pair_contacts", "rigid_fit", "rigid_body_contacts", "rigid_poses", "damping"]
    target = box.x[:1].copy()
    names = _names([box], [soft], pins={0: ([0], lambda t: target)})
    assert names[0] == "pins"
    # plasticity: last, only when a soft body's material flows (never for a rigid one)
    clay = Material(stiffness=0.3, self_collision=False, plastic_yield=0.05)
    assert _names([box], [clay]) == ["soft_shape_matching", "damping", "plasticity(8 particles)"]
    assert _names([box, other], [clay, Material(stiffness=1.0, plastic_yield=0.05)])[-1] == (
        "plasticity(8 particles)")
    assert not any(n.startswith("plasticity") for n in _names(
        [box], [Material(stiffness=1.0, plastic_yield=0.05)]))


@pytest.mark.parametrize("iterations", [1, 3])
def test_a_stage_the_scene_does_not_need_is_not_built(iterations):
    """No ground and one body: no contact stage exists, so none of their buffers either."""
    s = SolverSettings(substeps=2, iterations=iterations)
    model = Model.build([G.box(2, 2, 2, 0.1)], Material(stiffness=1.0), s)
    sim = Simulator(model, s)
    assert sim.work.v_pre.shape == (0, 3) and sim.work.shape.shape == (0, 6)
    assert sim.work.pairs.count.shape == (0,) and sim.work.planes.plane.shape == (0, 4)


def test_force_fields_are_a_stage_only_in_a_scene_with_forces():
    """Wind and point forces (issue 18) run first, right after the prediction, and only when
    the scene has a force field: without one the stage is not in the list (and so its kernels
    are never compiled: tests/test_solver_determinism.py)."""
    rigid = Material(stiffness=1.0)
    box = G.box(2, 2, 2, 0.1, (0.0, 0.0, 1.0))
    assert "forces" not in " ".join(_names([box], [rigid]))
    assert not Model.build([box], rigid).stages()["forces"]
    wind = ForceField(kind="wind", direction=(1.0, 0.0, 0.0))
    point = ForceField(kind="point", location=(0.0, 0.0, 0.0), strength=-1.0)
    assert _names([box], [rigid], forces=[wind, point]) == [
        "forces(1 wind, 1 point)", "rigid_fit", "rigid_poses"]


def test_fracture_runs_only_where_a_body_can_break():
    """Issue 18: the fracture stage (last) only with a break_strain > 0 on some body; a rigid
    breakable body asks for the velocities before the solve (its impact strain)."""
    box = G.box(2, 2, 2, 0.1, (0.0, 0.0, 1.0))
    soft = Material(stiffness=0.3, self_collision=False)
    assert not any(n.startswith("fracture") for n in _names([box], [soft]))
    brittle = Material(stiffness=0.3, self_collision=False, break_strain=0.1)
    edges = box.edge_count  # every edge once
    assert _names([box], [brittle]) == ["soft_shape_matching", "damping",
                                        f"fracture({edges} soft edges, 0 rigid edges)"]
    s = SolverSettings(substeps=2)
    rigid = Simulator(Model.build([box], [Material(stiffness=1.0, break_strain=0.1)], s), s)
    assert rigid.stage_names() == ["rigid_fit", "rigid_poses",
                                   f"fracture(0 soft edges, {edges} rigid edges)"]
    assert rigid.work.v_pre.shape == (8, 3)
