"""The particle preview: one solid, coloured ellipsoid per particle, beside the body it shows.

The preview object holds three points per particle (:func:`opd_core.preview.axis_points`: the
centre and the tips of two semi-axes) and a geometry-nodes modifier that puts an instanced
sphere on every centre, turned and stretched to the particle's ellipsoid. So the mesh stays small
(3 points instead of the 26 vertices a UV sphere needs; Suzanne's 1495 particles were 38,870
vertices of wireframe) and the preview can follow a bake the way the body does: its points are
animated by a point cache or shape keys (:func:`.output.write_bake`), and the spheres follow.

It is drawn in front of everything (``show_in_front``) in orange, so it reads against the solid
mesh it sits inside; it is not selectable or rendered, and it lives in the body's own collection.
Everything here is OPD's: the object is found by name (:data:`PREFIX`), the node group and
material carry ``opd_created``; nothing else is touched. Only the functions that build something
import numpy: panels ask :func:`is_shown` while drawing, before numpy may be importable.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import bpy

from . import env

if TYPE_CHECKING:
    import numpy as np

#: Name of an object's preview: this prefix and the object's name.
PREFIX = "OPD Preview: "

#: Names of OPD's shared data blocks (each also marked ``opd_created``).
NODE_GROUP = "OPD Particle Preview"
MATERIAL = "OPD Particles"
#: Bump when the node tree changes: an older tree with this name is rebuilt.
TREE_VERSION = 1
#: sRGB orange: reads against Blender's grey solid shading and its orange selection outline alike.
COLOR = (1.0, 0.42, 0.05, 1.0)
#: Subdivisions of the instanced ico sphere (2: 42 vertices, round enough when smooth shaded).
SPHERE_SUBDIVISIONS = 2
#: The mesh attributes of :func:`opd_core.preview.axis_point_links`, as the node tree reads them.
ATTRIBUTES = {"centre": ("opd_centre", "BOOLEAN"), "tip_a": ("opd_tip_a", "INT"),
              "tip_b": ("opd_tip_b", "INT"), "radius_c": ("opd_radius_c", "FLOAT")}


def preview_name(obj: Any) -> str:
    return PREFIX + obj.name


def preview_object(obj: Any) -> Any:
    """The preview object of ``obj``, or None."""
    return bpy.data.objects.get(preview_name(obj))


# ------------------------------------------------------------------ shared data blocks
def _material() -> Any:
    mat: Any = bpy.data.materials.get(MATERIAL)
    if mat is None or not mat.get("opd_created"):
        mat = bpy.data.materials.new(MATERIAL)
        mat["opd_created"] = True
    mat.diffuse_color = COLOR  # what solid shading shows (its default colour type is Material)
    mat.roughness = 0.6
    tree = getattr(mat, "node_tree", None)
    bsdf = tree.nodes.get("Principled BSDF") if tree is not None else None
    if bsdf is not None:  # Material Preview / Rendered shading use the nodes where they exist
        bsdf.inputs["Base Color"].default_value = COLOR
    return mat


def _socket(sockets: Any, name: str) -> Any:
    """The socket called ``name`` that is in use: Blender 3.x keeps one disabled socket per data
    type under the same name (Sample Index, Named Attribute), 4.x+ has one."""
    return next(s for s in sockets if s.name == name and s.enabled)


def _tree_sockets(tree: Any) -> None:
    if hasattr(tree, "interface"):  # 4.0+
        tree.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        tree.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    else:
        tree.inputs.new("NodeSocketGeometry", "Geometry")
        tree.outputs.new("NodeSocketGeometry", "Geometry")


def _node_tree(material: Any) -> Any:
    """The shared node group that turns axis points into ellipsoids (built once per file)."""
    tree: Any = bpy.data.node_groups.get(NODE_GROUP)
    if tree is not None and tree.get("opd_created") and tree.get("opd_version") == TREE_VERSION:
        return tree
    if tree is not None and tree.get("opd_created"):
        bpy.data.node_groups.remove(tree)
    tree = bpy.data.node_groups.new(NODE_GROUP, "GeometryNodeTree")
    tree["opd_created"] = True
    tree["opd_version"] = TREE_VERSION
    _tree_sockets(tree)
    nodes, links = tree.nodes, tree.links

    def node(kind: str, x: float, y: float, **props: Any) -> Any:
        n = nodes.new(kind)
        n.location = (x, y)
        for key, value in props.items():
            setattr(n, key, value)
        return n

    def attribute(key: str, y: float) -> Any:
        name, data_type = ATTRIBUTES[key]
        n = node("GeometryNodeInputNamedAttribute", -900, y, data_type=data_type)
        n.inputs["Name"].default_value = name
        return _socket(n.outputs, "Attribute")

    group_in = node("NodeGroupInput", -1100, 0)
    group_out = node("NodeGroupOutput", 700, 0)
    position = node("GeometryNodeInputPosition", -900, 200).outputs["Position"]
    geometry = group_in.outputs[0]

    def axis(tip_key: str, y: float) -> tuple[Any, Any]:
        """(centre → tip vector, its length) of every centre point."""
        sample = node("GeometryNodeSampleIndex", -650, y, data_type="FLOAT_VECTOR", domain="POINT")
        links.new(geometry, sample.inputs["Geometry"])
        links.new(position, _socket(sample.inputs, "Value"))
        links.new(attribute(tip_key, y - 150), sample.inputs["Index"])
        vector = node("ShaderNodeVectorMath", -400, y, operation="SUBTRACT")
        links.new(_socket(sample.outputs, "Value"), vector.inputs[0])
        links.new(position, vector.inputs[1])
        length = node("ShaderNodeVectorMath", -150, y - 150, operation="LENGTH")
        links.new(vector.outputs["Vector"], length.inputs[0])
        return vector.outputs["Vector"], length.outputs["Value"]

    axis_a, length_a = axis("tip_a", 400)
    axis_b, length_b = axis("tip_b", 0)
    # rotation: first axis along a, then turn about it until the second axis lies along b
    align_a = node("FunctionNodeAlignEulerToVector", -150, 500, axis="X")
    links.new(axis_a, align_a.inputs["Vector"])
    align_b = node("FunctionNodeAlignEulerToVector", 50, 300, axis="Y", pivot_axis="X")
    links.new(align_a.outputs["Rotation"], align_b.inputs["Rotation"])
    links.new(axis_b, align_b.inputs["Vector"])
    scale = node("ShaderNodeCombineXYZ", 50, 0)
    links.new(length_a, scale.inputs["X"])
    links.new(length_b, scale.inputs["Y"])
    links.new(attribute("radius_c", -300), scale.inputs["Z"])

    sphere = node("GeometryNodeMeshIcoSphere", -150, -350)
    sphere.inputs["Radius"].default_value = 1.0
    sphere.inputs["Subdivisions"].default_value = SPHERE_SUBDIVISIONS
    smooth = node("GeometryNodeSetShadeSmooth", 50, -350)
    links.new(sphere.outputs["Mesh"], smooth.inputs[0])
    shaded = node("GeometryNodeSetMaterial", 250, -350)
    shaded.inputs["Material"].default_value = material
    links.new(smooth.outputs[0], shaded.inputs["Geometry"])

    instances = node("GeometryNodeInstanceOnPoints", 450, 0)
    links.new(geometry, instances.inputs["Points"])
    links.new(attribute("centre", -500), instances.inputs["Selection"])
    links.new(shaded.outputs["Geometry"], instances.inputs["Instance"])
    rotation = instances.inputs["Rotation"]
    if rotation.bl_idname == "NodeSocketRotation":  # 4.2+: rotations are their own socket type
        to_rotation = node("FunctionNodeEulerToRotation", 250, 300)
        links.new(align_b.outputs["Rotation"], to_rotation.inputs[0])
        links.new(to_rotation.outputs[0], rotation)
    else:
        links.new(align_b.outputs["Rotation"], rotation)
    links.new(scale.outputs["Vector"], instances.inputs["Scale"])
    links.new(instances.outputs["Instances"], group_out.inputs[0])
    return tree


# ------------------------------------------------------------------ the preview object
def _fill_mesh(mesh: Any, points: np.ndarray, links: dict[str, np.ndarray]) -> None:
    from . import convert

    mesh.clear_geometry()
    mesh.vertices.add(points.shape[0])
    convert.set_positions(mesh.vertices, points)
    for key, (name, data_type) in ATTRIBUTES.items():
        old = mesh.attributes.get(name)
        if old is not None:
            mesh.attributes.remove(old)
        mesh.attributes.new(name, data_type, "POINT").data.foreach_set("value", links[key].ravel())
    mesh.update()


def write_preview(context: Any, obj: Any, graph: Any, show: bool = True) -> Any:
    """Show ``graph`` (world space) as the preview of ``obj``, replacing any earlier preview.

    A preview that exists keeps its object (and so whether it is hidden); its mesh and any baked
    motion are replaced. A new one is linked into the collections of ``obj``, visible if ``show``.
    """
    preview = env.core_module("preview")
    points = preview.axis_points(graph.x, graph.q, graph.radii)
    links = preview.axis_point_links(graph.radii)
    name = preview_name(obj)
    prev: Any = bpy.data.objects.get(name)
    new = prev is None
    if prev is not None:
        from . import output

        output.remove_outputs(prev)  # motion of an earlier bake: it showed other particles
        mesh = prev.data
    else:
        mesh = bpy.data.meshes.new(name)
        prev = bpy.data.objects.new(name, mesh)
        collections = list(obj.users_collection) or [context.scene.collection]
        for collection in collections:
            collection.objects.link(prev)
    _fill_mesh(mesh, points, links)
    material = _material()
    if not mesh.materials:
        mesh.materials.append(material)
    prev.hide_render = True
    prev.hide_select = True
    prev.show_in_front = True  # inside a solid mesh it would be hidden; drawn in front it is not
    prev.color = COLOR
    prev["opd_created"] = True
    mod = next((m for m in prev.modifiers if m.type == "NODES" and m.name == NODE_GROUP), None)
    if mod is None:
        mod = prev.modifiers.new(NODE_GROUP, "NODES")
    mod.node_group = _node_tree(material)
    prev.display_type = "TEXTURED"  # previews of OPD 0.1 were wireframes
    if new and not show:
        view_layer = context.view_layer
        if view_layer is not None and prev.name in view_layer.objects:
            prev.hide_set(True, view_layer=view_layer)
    return prev


def remove_preview(obj: Any) -> None:
    """Delete the preview of ``obj`` and its baked motion (the shared node group stays)."""
    prev = preview_object(obj)
    if prev is None:
        return
    from . import output

    output.remove_outputs(prev)
    mesh = prev.data
    bpy.data.objects.remove(prev)
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)


def is_shown(obj: Any, view_layer: Any) -> bool:
    """True when the preview exists and is visible in ``view_layer`` (the outliner's eye)."""
    prev = preview_object(obj)
    if prev is None or view_layer is None or prev.name not in view_layer.objects:
        return False
    return not prev.hide_get(view_layer=view_layer)


def set_shown(obj: Any, view_layer: Any, shown: bool) -> bool:
    """Show or hide the preview (the outliner's eye); False when there is none to show."""
    prev = preview_object(obj)
    if prev is None or view_layer is None or prev.name not in view_layer.objects:
        return False
    prev.hide_set(not shown, view_layer=view_layer)
    return True


def motion(particles: dict[str, np.ndarray], body_index: int) -> np.ndarray:
    """(F, 3N, 3) float32 axis points of body ``body_index`` in every frame of ``particles.npz``."""
    import numpy as np

    preview = env.core_module("preview")
    start, end = int(particles["object_offsets"][body_index]), int(particles["object_offsets"][body_index + 1])
    points = preview.axis_points(particles["x"][:, start:end], particles["q"][:, start:end],
                                 particles["radii"][start:end])
    return np.ascontiguousarray(points, dtype=np.float32)
