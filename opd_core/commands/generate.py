"""``python -m opd_core generate MESH -o GRAPH.npz``: fill a mesh with oriented particles."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "generate the ellipsoid graph of a mesh file and print its summary"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", help="mesh file (ply, obj, stl, off, glb, gltf), metres")
    parser.add_argument("-o", "--output", required=True, metavar="GRAPH.npz", help="graph file to write")
    parser.add_argument("--max-radius", type=float, metavar="R",
                        help="largest ellipsoid semi-axis, metres (about the mesh's size or larger: "
                             "the coarsest graph, down to one particle, and a warning)")
    parser.add_argument("--num-candidate-centers", type=int, metavar="N", help="candidate centres (about the particle count)")
    parser.add_argument("--max-distance-neighbors", type=float, metavar="D", help="longest edge, metres")
    parser.add_argument("--max-num-neighbors", type=int, metavar="K", help="most edges per particle")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    parser.add_argument("--density", type=float, default=1000.0, metavar="RHO", help="kg/m³ (default 1000)")
    parser.add_argument("--preview", metavar="OUT.ply", help="also write the ellipsoids as a PLY mesh")


def format_summary(graph) -> str:
    """The lines ``generate`` prints: particles, edges, degree range, components, coverage, seconds."""
    s = graph.meta["stats"]
    r = graph.meta["resolved"]
    return "\n".join([
        f"particles: {s['particles']}" + (f" ({s['sheet_particles']} on open sheets)" if s["sheet_particles"] else ""),
        f"edges: {s['edges']}",
        f"degree: {s['degree_min']}..{s['degree_max']} (mean {s['degree_mean']:.2f})",
        f"components: {s['components']}",
        f"coverage: {100 * s['coverage']:.1f}% of the solid inside the ellipsoids "
        f"({100 * s.get('coverage_interior', s['coverage']):.1f}% half a spacing in), "
        f"{100 * s['outside']:.1f}% of the ellipsoid volume outside the mesh",
        f"settings: max_radius {r['max_radius']:.4g} m, max_distance_neighbors "
        f"{r['max_distance_neighbors']:.4g} m, max_num_neighbors {r['max_num_neighbors']}, "
        f"num_candidate_centers {r['num_candidate_centers']}, seed {r['seed']}, density {r['density']:g} kg/m³",
        f"seconds: {s['seconds']:.2f}",
    ])


def run(args: argparse.Namespace) -> int:
    import warnings

    from ..errors import InputError
    from ..generator import GeneratorSettings, GeneratorWarning, generate_graph
    from ..meshio import load_mesh

    out = Path(args.output)
    if out.suffix != ".npz":
        raise InputError(f"-o {args.output!r}: the graph file must end in .npz; rename the output")
    if args.preview is not None and Path(args.preview).suffix.lower() != ".ply":
        raise InputError(f"--preview {args.preview!r}: the preview must be a .ply file; rename it")
    settings = GeneratorSettings(
        max_radius=args.max_radius, num_candidate_centers=args.num_candidate_centers,
        max_distance_neighbors=args.max_distance_neighbors, max_num_neighbors=args.max_num_neighbors,
        seed=args.seed, density=args.density,
    )
    mesh = load_mesh(args.mesh)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GeneratorWarning)  # printed below from meta
        graph = generate_graph(mesh.vertices, mesh.faces, settings)
    graph.meta["source"] = str(args.mesh)
    graph.save(out)
    print(format_summary(graph))
    print(f"wrote {out}")
    if args.preview:
        from ..preview import ellipsoid_mesh, write_ply

        v, f = ellipsoid_mesh(graph)
        write_ply(args.preview, v, f)
        print(f"wrote {args.preview} ({graph.particle_count} ellipsoids)")
    for message in graph.meta["warnings"]:
        sys.stderr.write(f"warning: {message}\n")
    return 0
