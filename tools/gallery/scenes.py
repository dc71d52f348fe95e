"""The gallery's scenes: the seed's experiments, their variants, and baking them.

Each :class:`GalleryScene` names a scene file of ``examples/seed/`` and the variants the seed
compared (damping on and off, three bounce values, three friction set-ups, ...).
:func:`run_scene` bakes every variant with :func:`opd_core.bake.bake` (the graphs are generated
once per scene, so all variants simulate the same particles) and returns :class:`Run` objects
for :mod:`.measure` and :mod:`.draw`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from opd_core.errors import InputError
from opd_core.pc2 import read_pc2

#: Folder of the bundled seed scenes.
SCENE_DIR = Path(__file__).resolve().parents[2] / "examples" / "seed"


# --------------------------------------------------------------------------- scenes and variants
@dataclass(frozen=True)
class Variant:
    """One version of a scene: material fields for every body (or per body), ground, solver."""

    label: str
    material: dict[str, Any] = field(default_factory=dict)
    body_material: dict[str, dict[str, Any]] = field(default_factory=dict)
    ground: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class GalleryScene:
    name: str
    title: str
    variants: tuple[Variant, ...] = (Variant("OPD"),)
    folder: Path = SCENE_DIR     # where ``<name>.toml`` is: examples/seed/, or examples/

    @property
    def path(self) -> Path:
        return self.folder / f"{self.name}.toml"


SCENES: dict[str, GalleryScene] = {s.name: s for s in (
    GalleryScene("damping", "PBD 2007 damping: wobble removed, rigid motion kept", (
        Variant("damping 0", material={"damping": 0.0}),
        Variant("damping 0.5", material={"damping": 0.5}),
    )),
    GalleryScene("generator", "generator at the seed's settings, dropped"),
    GalleryScene("stiffness", "stiffness 0.005 (left) and 1 (right)"),
    GalleryScene("bounce", "bounce (the seed's σ) 1, 0.5, 0", (
        Variant("bounce 1 (σ = 1000)", material={"bounce": 1.0}, ground={"bounce": 1.0}),
        Variant("bounce 0.5", material={"bounce": 0.5}, ground={"bounce": 0.5}),
        Variant("bounce 0 (σ = 0.01)", material={"bounce": 0.0}, ground={"bounce": 0.0}),
    )),
    GalleryScene("friction", "sled and rider: friction off, ground only, particles only", (
        Variant("no friction"),
        Variant("ground friction only", ground={"static_friction": 2.0, "dynamic_friction": 2.0}),
        Variant("particle friction only",
                body_material={"rider": {"static_friction": 2.0, "dynamic_friction": 2.0}}),
    )),
    GalleryScene("skinning", "the skinned Duck"),
    GalleryScene("timestep", "frame step 3e-2 s: the seed's 1 substep, OPD's 16, reference 128", (
        Variant("1 substep (the seed)", solver={"substeps": 1}),
        Variant("16 substeps (scene)"),
        Variant("128 substeps (reference)", solver={"substeps": 128}),
    )),
    GalleryScene("ducks", "three Ducks dropped onto each other"),
    # the material presets (issue 18): examples/presets.toml, not a seed experiment
    GalleryScene("presets", "the seven material presets, 20 cm balls dropped from 20 cm",
                 folder=SCENE_DIR.parent),
)}


def get_scene(name: str) -> GalleryScene:
    try:
        return SCENES[name]
    except KeyError:
        raise InputError(f"gallery scene {name!r} does not exist; choose from {', '.join(SCENES)}") from None


def load_scene(name: str):
    """The scene file of ``name`` with its particle graphs generated (shared by the variants)."""
    from opd_core.generator import generate_graph
    from opd_core.scene import Scene
    import warnings

    scene = Scene.load(get_scene(name).path)
    bodies = []
    for body in scene.bodies:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = generate_graph(body.world_vertices(), body.faces, body.generator)
        bodies.append(dataclasses.replace(body, graph=graph))
    return dataclasses.replace(scene, bodies=tuple(bodies))


def apply_variant(scene, variant: Variant):
    """``scene`` with ``variant``'s overrides (validated by the dataclasses)."""
    bodies = []
    for body in scene.bodies:
        fields = {**variant.material, **variant.body_material.get(body.name, {})}
        bodies.append(dataclasses.replace(body, material=dataclasses.replace(body.material, **fields))
                      if fields else body)
    changes: dict[str, Any] = {"bodies": tuple(bodies)}
    if variant.ground:
        changes["ground"] = dataclasses.replace(scene.ground, **variant.ground)
    if variant.solver:
        changes["solver"] = dataclasses.replace(scene.solver, **variant.solver)
    return dataclasses.replace(scene, **changes)


# --------------------------------------------------------------------------- runs
@dataclass
class Run:
    """One baked variant: particle frames and what is needed to measure them.

    ``x`` (F, N, 3) and ``q`` (F, N, 4) are the particle frames (frame 0 = rest), ``offsets``
    (K+1,) the particle range of each body, ``names`` the body names, ``graphs`` the world-space
    graphs, ``fps`` the frame rate, ``out_dir`` the bake folder (PC2 files, bake.json).
    """

    label: str
    scene: Any
    x: np.ndarray
    q: np.ndarray
    offsets: np.ndarray
    names: list[str]
    graphs: list[Any]
    fps: float
    out_dir: Path
    bake_json: dict[str, Any]

    def body(self, name: str) -> int:
        return self.names.index(name)

    def part(self, k: int, arr: np.ndarray) -> np.ndarray:
        return arr[:, self.offsets[k]:self.offsets[k + 1]]

    def mass(self, k: int) -> np.ndarray:
        return self.graphs[k].m

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.x.shape[0]) / self.fps

    def vertices(self, k: int) -> np.ndarray:
        """(F, V, 3) skinned vertices of body k in world space (from its PC2 file)."""
        from opd_core.scene import transform_points

        pc2 = read_pc2(self.out_dir / self.bake_json["outputs"]["pc2"][self.names[k]])
        body = self.scene.bodies[k]
        return np.stack([transform_points(body.matrix_world, f) for f in np.asarray(pc2.positions)])


def bake_run(scene, out_dir: str | os.PathLike[str], label: str = "OPD") -> Run:
    """Bake ``scene`` (graphs already set) into ``out_dir`` and load the frames."""
    from opd_core.bake import bake, load_particles

    result = bake(scene, out_dir, checkpoint_every=0)
    if result.guard is not None:
        raise result.guard
    p = load_particles(result.particles_npz)
    info = json.loads(Path(result.bake_json).read_text())
    return Run(label=label, scene=scene, x=p["x"], q=p["q"], offsets=p["object_offsets"],
               names=[str(n) for n in p["names"]], graphs=[b.graph for b in scene.bodies],
               fps=float(scene.solver.fps), out_dir=Path(out_dir), bake_json=info)


def run_scene(name: str, out_dir: str | os.PathLike[str]) -> list[Run]:
    """Bake every variant of gallery scene ``name`` into ``out_dir/<variant index>``."""
    gs = get_scene(name)
    scene = load_scene(name)
    return [bake_run(apply_variant(scene, v), Path(out_dir) / f"v{i}", v.label)
            for i, v in enumerate(gs.variants)]
