"""Datablock building blocks: a tracker that undoes a failed import, the Gaussian geometry-nodes
group, and emission materials that read colour / opacity attributes.

Colours: maps and scene points store sRGB values in [0, 1]; Blender colour attributes are linear,
so ``srgb_to_linear`` converts once when an attribute is written.
"""

from __future__ import annotations

import bpy
import numpy as np

NODE_GROUP = "blendslam Gaussians"
NODE_GROUP_VERSION = 1
MAT_INSTANCES = "blendslam Gaussians (ellipsoids)"
MAT_POINTS = "blendslam Gaussians (points)"

_COLLECTIONS = {bpy.types.Object: "objects", bpy.types.Mesh: "meshes", bpy.types.Curve: "curves",
                bpy.types.Camera: "cameras", bpy.types.Material: "materials", bpy.types.NodeTree: "node_groups",
                bpy.types.Action: "actions", bpy.types.Collection: "collections"}


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, np.float32), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """The inverse of ``srgb_to_linear``."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def rgba(rgb_linear: np.ndarray) -> np.ndarray:
    """[N, 3] -> flat [N * 4] float32 with alpha 1 (what FLOAT_COLOR ``foreach_set('color')`` takes)."""
    out = np.ones((len(rgb_linear), 4), np.float32)
    out[:, :3] = rgb_linear
    return out.ravel()


class Created:
    """Records every datablock an import makes; ``undo()`` removes them all (newest first)."""

    def __init__(self):
        self.items = []

    def add(self, block):
        self.items.append(block)
        return block

    def undo(self) -> None:
        for block in reversed(self.items):
            coll = next((getattr(bpy.data, name) for t, name in _COLLECTIONS.items() if isinstance(block, t)), None)
            try:
                if coll is not None and block.name in coll and coll[block.name] == block:
                    coll.remove(block)
            except ReferenceError:  # already gone with its owner
                pass
        self.items.clear()


def set_attribute(mesh, name: str, kind: str, values: np.ndarray, domain: str = "POINT"):
    """Create (or replace) a mesh attribute and fill it with one ``foreach_set`` (never a loop per element)."""
    if name in mesh.attributes:
        mesh.attributes.remove(mesh.attributes[name])
    attr = mesh.attributes.new(name, kind, domain)
    key = {"FLOAT_VECTOR": "vector", "FLOAT_COLOR": "color"}.get(kind, "value")
    dtype = np.int32 if kind in ("INT", "BOOLEAN") else np.float32
    attr.data.foreach_set(key, np.ascontiguousarray(values, dtype=dtype).ravel())
    return attr


def points_mesh(name: str, points: np.ndarray, created: Created):
    """A mesh of loose vertices at ``points`` [N, 3]."""
    mesh = created.add(bpy.data.meshes.new(name))
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", np.ascontiguousarray(points, np.float32).ravel())
    return mesh


def emission_material(name: str, created: Created, color=(1.0, 1.0, 1.0), attribute: str | None = None,
                      attribute_type: str = "GEOMETRY", opacity_attribute: str | None = None):
    """Unlit material: a constant colour or a colour attribute, optionally blended by an opacity attribute.
    ``attribute_type`` INSTANCER reads the attributes geometry nodes put on each instance."""
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat
    mat = created.add(bpy.data.materials.new(name))
    if bpy.app.version < (5, 0, 0):  # always on (and deprecated) from 5.0
        mat.use_nodes = True
    mat.diffuse_color = (*color, 1.0)  # the Solid viewport's colour
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*color, 1.0)
    if attribute:
        a = nt.nodes.new("ShaderNodeAttribute")
        a.attribute_type, a.attribute_name = attribute_type, attribute
        nt.links.new(a.outputs["Color"], em.inputs["Color"])
    shader = em.outputs["Emission"]
    if opacity_attribute:
        o = nt.nodes.new("ShaderNodeAttribute")
        o.attribute_type, o.attribute_name = attribute_type, opacity_attribute
        mix = nt.nodes.new("ShaderNodeMixShader")
        tr = nt.nodes.new("ShaderNodeBsdfTransparent")
        nt.links.new(o.outputs["Fac"], mix.inputs["Fac"])
        nt.links.new(tr.outputs["BSDF"], mix.inputs[1])
        nt.links.new(em.outputs["Emission"], mix.inputs[2])
        shader = mix.outputs["Shader"]
    nt.links.new(shader, out.inputs["Surface"])
    return mat


def _socket(ng, name, kind, default=None, lo=None, hi=None, in_out="INPUT"):
    s = ng.interface.new_socket(name, in_out=in_out, socket_type=kind)
    if default is not None:
        s.default_value = default
    if lo is not None:
        s.min_value = lo
    if hi is not None:
        s.max_value = hi
    return s


def gaussian_node_group(created: Created):
    """The geometry-nodes group that draws a map's vertices as Gaussians.

    Inputs: Ellipsoids (on: an ico sphere per Gaussian, rotated by the ``rotation`` quaternion
    attribute and scaled by ``scale`` x Size; off: points of radius Size x mean scale), Min Opacity
    (drop fainter Gaussians), Cut Normal / Cut Height (drop points with dot(position, normal) >
    height, in the object's coordinates: a cutaway, e.g. a room's ceiling), Detail (ico sphere
    subdivisions). Colour and opacity come from the ``display_color`` and ``opacity`` attributes,
    which the materials read (per instance, or per point).
    """
    ng = bpy.data.node_groups.get(NODE_GROUP)
    if ng is not None and ng.get("blendslam_version") == NODE_GROUP_VERSION:
        return ng
    ng = created.add(bpy.data.node_groups.new(NODE_GROUP, "GeometryNodeTree"))
    ng["blendslam_version"] = NODE_GROUP_VERSION
    _socket(ng, "Geometry", "NodeSocketGeometry")
    _socket(ng, "Ellipsoids", "NodeSocketBool", True)
    _socket(ng, "Size", "NodeSocketFloat", 1.5, 0.0, 100.0)
    _socket(ng, "Min Opacity", "NodeSocketFloat", 0.0, 0.0, 1.0)
    _socket(ng, "Cut Normal", "NodeSocketVector", (0.0, 0.0, 1.0))
    _socket(ng, "Cut Height", "NodeSocketFloat", 1.0e6)
    _socket(ng, "Detail", "NodeSocketInt", 1, 0, 4)
    _socket(ng, "Geometry", "NodeSocketGeometry", in_out="OUTPUT")
    N, L = ng.nodes, ng.links
    gi, go = N.new("NodeGroupInput"), N.new("NodeGroupOutput")

    def attr(name, dtype):
        a = N.new("GeometryNodeInputNamedAttribute")
        a.data_type = dtype
        a.inputs["Name"].default_value = name
        return a.outputs["Attribute"]

    def math(op, a, b, vector=False):
        n = N.new("ShaderNodeVectorMath" if vector else "ShaderNodeMath")
        n.operation = op
        for i, v in enumerate((a, b)):  # sockets are linked, constants set
            if isinstance(v, bpy.types.NodeSocket):
                L.new(v, n.inputs[i])
            else:
                n.inputs[i].default_value = v
        return n.outputs["Value" if (not vector or op in ("DOT_PRODUCT", "LENGTH")) else "Vector"]

    # drop: opacity below Min Opacity, or beyond the cut plane
    faint = math("LESS_THAN", attr("opacity", "FLOAT"), gi.outputs["Min Opacity"])
    side = math("DOT_PRODUCT", N.new("GeometryNodeInputPosition").outputs["Position"], gi.outputs["Cut Normal"], True)
    cut = math("GREATER_THAN", side, gi.outputs["Cut Height"])
    drop = N.new("GeometryNodeDeleteGeometry")
    drop.domain = "POINT"
    L.new(gi.outputs["Geometry"], drop.inputs["Geometry"])
    L.new(math("MAXIMUM", faint, cut), drop.inputs["Selection"])
    kept = drop.outputs["Geometry"]
    scale = attr("scale", "FLOAT_VECTOR")
    # ellipsoids
    ico = N.new("GeometryNodeMeshIcoSphere")
    ico.inputs["Radius"].default_value = 1.0
    L.new(gi.outputs["Detail"], ico.inputs["Subdivisions"])
    inst = N.new("GeometryNodeInstanceOnPoints")
    L.new(kept, inst.inputs["Points"])
    L.new(ico.outputs["Mesh"], inst.inputs["Instance"])
    L.new(attr("rotation", "QUATERNION"), inst.inputs["Rotation"])
    sized = N.new("ShaderNodeVectorMath")
    sized.operation = "SCALE"
    L.new(scale, sized.inputs[0])
    L.new(gi.outputs["Size"], sized.inputs["Scale"])
    L.new(sized.outputs["Vector"], inst.inputs["Scale"])
    mat_i = N.new("GeometryNodeSetMaterial")
    mat_i.inputs["Material"].default_value = emission_material(
        MAT_INSTANCES, created, (0.7, 0.7, 0.7), "display_color", "INSTANCER", "opacity")
    L.new(inst.outputs["Instances"], mat_i.inputs["Geometry"])
    # points
    pts = N.new("GeometryNodeMeshToPoints")
    L.new(kept, pts.inputs["Mesh"])
    mean_scale = math("DOT_PRODUCT", scale, (1 / 3, 1 / 3, 1 / 3), True)
    L.new(math("MULTIPLY", mean_scale, gi.outputs["Size"]), pts.inputs["Radius"])
    mat_p = N.new("GeometryNodeSetMaterial")
    mat_p.inputs["Material"].default_value = emission_material(
        MAT_POINTS, created, (0.7, 0.7, 0.7), "display_color", "GEOMETRY", "opacity")
    L.new(pts.outputs["Points"], mat_p.inputs["Geometry"])
    sw = N.new("GeometryNodeSwitch")
    sw.input_type = "GEOMETRY"
    L.new(gi.outputs["Ellipsoids"], sw.inputs["Switch"])
    L.new(mat_p.outputs["Geometry"], sw.inputs["False"])
    L.new(mat_i.outputs["Geometry"], sw.inputs["True"])
    L.new(sw.outputs["Output"], go.inputs["Geometry"])
    return ng


def modifier_input(mod, name: str, value=None):
    """Get (or with ``value``, set) a geometry-nodes modifier input by its socket name."""
    item = next(i for i in mod.node_group.interface.items_tree if getattr(i, "in_out", "") == "INPUT" and i.name == name)
    if value is not None:
        mod[item.identifier] = value
    return mod[item.identifier]


def link(obj, collection):
    collection.objects.link(obj)
    return obj
