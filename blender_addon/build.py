"""Datablock building blocks: a tracker that undoes a failed import, the Gaussian geometry-nodes
group, and emission materials that read colour / opacity attributes.

Colours: maps and scene points store sRGB values in [0, 1]; Blender colour attributes are linear,
so ``srgb_to_linear`` converts once when an attribute is written.
"""

from __future__ import annotations

import bpy
import numpy as np

NODE_GROUP = "blendslam Gaussians"
NODE_GROUP_VERSION = 3
MAT_INSTANCES = "blendslam Gaussians (ellipsoids)"
MAT_POINTS = "blendslam Gaussians (points)"
MAT_SPLATS = "blendslam Gaussians (splats)"
DISPLAY_COLOR = "display_color"  # the attribute every material and the Solid viewport (Attribute colour) read
SPLAT_SIGMAS = 3.0  # splat mode: each ellipsoid reaches 3 sigma, where 3DGS truncates a Gaussian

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
    if name == DISPLAY_COLOR:  # Solid shading's "Attribute" colour shows the active colour attribute
        mesh.color_attributes.active_color = mesh.color_attributes[name]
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


def splat_material(created: Created):
    """The Gaussian falloff material for an ellipsoid instance that reaches SPLAT_SIGMAS sigma: emission of
    ``display_color`` blended by ``opacity x exp(-d^2 / 2)``, d the distance (in sigmas) from the Gaussian's
    centre to the viewing ray, which is where the ray meets the 3D Gaussian's maximum, i.e. the projected 2D
    Gaussian's value at the pixel (3DGS' compositing weight; alpha clamped at 0.99 as there). The distance
    is computed in the instance's own space (the unit ico sphere: its transform holds the rotation and the
    anisotropic scale, so the ray stays a line and distances are in units of SPLAT_SIGMAS sigma); back faces
    are transparent so each Gaussian counts once. Cycles composites the hits front to back."""
    mat = bpy.data.materials.get(MAT_SPLATS)
    if mat is not None:
        return mat
    mat = created.add(bpy.data.materials.new(MAT_SPLATS))
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    mat.diffuse_color = (0.7, 0.7, 0.7, 1.0)
    nt = mat.node_tree
    nt.nodes.clear()
    N, L = nt.nodes, nt.links

    def node(kind, **props):
        n = N.new(kind)
        for k, v in props.items():
            setattr(n, k, v)
        return n

    def vmath(op, a, b=None):
        n = node("ShaderNodeVectorMath", operation=op)
        L.new(a, n.inputs[0])
        if b is not None:
            L.new(b, n.inputs[1])
        return n.outputs["Value" if op in ("DOT_PRODUCT", "LENGTH") else "Vector"]

    def fmath(op, a, b=None, clamp=False):
        n = node("ShaderNodeMath", operation=op, use_clamp=clamp)
        for i, v in enumerate((a, b)):
            if v is None:
                continue
            if isinstance(v, bpy.types.NodeSocket):
                L.new(v, n.inputs[i])
            else:
                n.inputs[i].default_value = v
        return n.outputs["Value"]

    tc, geo = node("ShaderNodeTexCoord"), node("ShaderNodeNewGeometry")
    p = tc.outputs["Object"]  # the hit point in the instance's space
    to_obj = node("ShaderNodeVectorTransform", vector_type="VECTOR", convert_from="WORLD", convert_to="OBJECT")
    L.new(geo.outputs["Incoming"], to_obj.inputs["Vector"])
    v = vmath("NORMALIZE", to_obj.outputs["Vector"])
    along = vmath("DOT_PRODUCT", p, v)
    d2 = fmath("SUBTRACT", vmath("DOT_PRODUCT", p, p), fmath("MULTIPLY", along, along))  # |p|^2 - (p.v)^2
    g = fmath("EXPONENT", fmath("MULTIPLY", d2, -0.5 * SPLAT_SIGMAS * SPLAT_SIGMAS))
    op = node("ShaderNodeAttribute", attribute_type="INSTANCER", attribute_name="opacity")
    alpha = fmath("MINIMUM", fmath("MULTIPLY", g, op.outputs["Fac"]), 0.99)
    alpha = fmath("MULTIPLY", alpha, fmath("SUBTRACT", 1.0, geo.outputs["Backfacing"]))
    col = node("ShaderNodeAttribute", attribute_type="INSTANCER", attribute_name=DISPLAY_COLOR)
    # sRGB Blending: emit the sRGB-encoded colour (1.055 c^(1/2.4) - 0.055; the linear toe below 0.0031
    # left out) so that, with the view transform Raw, Cycles composites display-referred colours as 3DGS
    # does; off: linear colours, composited in linear light, for the Standard view transform
    gam = node("ShaderNodeGamma")
    L.new(col.outputs["Color"], gam.inputs["Color"])
    gam.inputs["Gamma"].default_value = 1 / 2.4
    enc = node("ShaderNodeVectorMath", operation="MULTIPLY_ADD")
    L.new(gam.outputs["Color"], enc.inputs[0])
    enc.inputs[1].default_value, enc.inputs[2].default_value = (1.055,) * 3, (-0.055,) * 3
    enc = vmath("MAXIMUM", enc.outputs["Vector"], node("ShaderNodeCombineXYZ").outputs["Vector"])
    flag = node("ShaderNodeAttribute", attribute_type="INSTANCER", attribute_name="blendslam_srgb_blend")
    pick = node("ShaderNodeMix", data_type="RGBA")
    L.new(flag.outputs["Fac"], pick.inputs["Factor"])
    a, b = [i for i in pick.inputs if i.type == "RGBA"][:2]  # the colour A / B (the node has one pair per type)
    L.new(col.outputs["Color"], a)
    L.new(enc, b)
    em, tr = node("ShaderNodeEmission"), node("ShaderNodeBsdfTransparent")
    L.new(next(o for o in pick.outputs if o.type == "RGBA"), em.inputs["Color"])
    mix = node("ShaderNodeMixShader")
    L.new(alpha, mix.inputs["Fac"])
    L.new(tr.outputs["BSDF"], mix.inputs[1])
    L.new(em.outputs["Emission"], mix.inputs[2])
    out = node("ShaderNodeOutputMaterial")
    L.new(mix.outputs["Shader"], out.inputs["Surface"])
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
    (drop fainter Gaussians), Hide Sky (drop those whose ``sky`` attribute is set: S3PO-GS' sky), Cut Normal / Cut Height (drop points with dot(position, normal) >
    height, in the object's coordinates: a cutaway, e.g. a room's ceiling), Detail (ico sphere
    subdivisions), Solid Colours (ellipsoids realized into one mesh that keeps the input's active
    colour attribute, so Solid shading with Attribute colour shows each Gaussian's colour; costs
    memory: off for big maps), Splats (each Gaussian an ellipsoid to 3 sigma with the falloff
    material, so a Cycles render through the imported camera resembles the core's own render), sRGB
    Blending (splats composite sRGB-encoded colours: 3DGS' blending, right with the view transform Raw).
    Colour and opacity come from the ``display_color`` and ``opacity`` attributes, which the
    materials read (per instance, or per point).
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
    _socket(ng, "Hide Sky", "NodeSocketBool", False)
    _socket(ng, "Cut Normal", "NodeSocketVector", (0.0, 0.0, 1.0))
    _socket(ng, "Cut Height", "NodeSocketFloat", 1.0e6)
    _socket(ng, "Detail", "NodeSocketInt", 1, 0, 4)
    _socket(ng, "Solid Colours", "NodeSocketBool", True)
    _socket(ng, "Splats", "NodeSocketBool", False)
    _socket(ng, "sRGB Blending", "NodeSocketBool", False)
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
    sky = math("MULTIPLY", attr("sky", "INT"), gi.outputs["Hide Sky"])  # the attribute is 0 where absent
    L.new(math("MAXIMUM", math("MAXIMUM", faint, cut), sky), drop.inputs["Selection"])
    kept = drop.outputs["Geometry"]
    scale = attr("scale", "FLOAT_VECTOR")
    ico = N.new("GeometryNodeMeshIcoSphere")
    ico.inputs["Radius"].default_value = 1.0
    L.new(gi.outputs["Detail"], ico.inputs["Subdivisions"])

    def ellipsoids(sigmas):
        """An ico sphere per kept point, rotated by ``rotation``, scaled by ``scale`` x sigmas (socket or number)."""
        inst = N.new("GeometryNodeInstanceOnPoints")
        L.new(kept, inst.inputs["Points"])
        L.new(ico.outputs["Mesh"], inst.inputs["Instance"])
        L.new(attr("rotation", "QUATERNION"), inst.inputs["Rotation"])
        sized = N.new("ShaderNodeVectorMath")
        sized.operation = "SCALE"
        L.new(scale, sized.inputs[0])
        if isinstance(sigmas, bpy.types.NodeSocket):
            L.new(sigmas, sized.inputs["Scale"])
        else:
            sized.inputs["Scale"].default_value = sigmas
        L.new(sized.outputs["Vector"], inst.inputs["Scale"])
        return inst.outputs["Instances"]

    def switch(flag, off, on):
        sw = N.new("GeometryNodeSwitch")
        sw.input_type = "GEOMETRY"
        L.new(flag, sw.inputs["Switch"])
        L.new(off, sw.inputs["False"])
        L.new(on, sw.inputs["True"])
        return sw.outputs["Output"]

    # ellipsoids
    inst = ellipsoids(gi.outputs["Size"])
    mat_i = N.new("GeometryNodeSetMaterial")
    mat_i.inputs["Material"].default_value = emission_material(
        MAT_INSTANCES, created, (0.7, 0.7, 0.7), "display_color", "INSTANCER", "opacity")
    L.new(inst, mat_i.inputs["Geometry"])
    # the same, realized and joined after the kept points (the first mesh of a join lends the result
    # its active colour attribute: the Solid viewport's Attribute colour); realized instance attributes
    # are point attributes, which the points material reads
    slim = inst
    for name in ("scale", "rotation", "color", "class_id", "query_score", "query_class"):  # only colour + opacity
        rm = N.new("GeometryNodeRemoveAttribute")                                          # go on to every vertex
        L.new(slim, rm.inputs["Geometry"])
        rm.inputs["Name"].default_value = name
        slim = rm.outputs["Geometry"]
    real = N.new("GeometryNodeRealizeInstances")
    L.new(slim, real.inputs["Geometry"])
    mat_r = N.new("GeometryNodeSetMaterial")
    L.new(real.outputs["Geometry"], mat_r.inputs["Geometry"])
    join = N.new("GeometryNodeJoinGeometry")
    L.new(mat_r.outputs["Geometry"], join.inputs["Geometry"])
    L.new(kept, join.inputs["Geometry"])
    _put_first(join.inputs["Geometry"], drop)
    solid = switch(gi.outputs["Solid Colours"], mat_i.outputs["Geometry"], join.outputs["Geometry"])
    # splats: ellipsoids to SPLAT_SIGMAS sigma with the falloff material (instances: it needs their space)
    blend = N.new("GeometryNodeStoreNamedAttribute")  # the material's switch, per instance
    blend.data_type, blend.domain = "FLOAT", "INSTANCE"
    blend.inputs["Name"].default_value = "blendslam_srgb_blend"
    L.new(ellipsoids(SPLAT_SIGMAS), blend.inputs["Geometry"])
    L.new(gi.outputs["sRGB Blending"], blend.inputs["Value"])
    mat_s = N.new("GeometryNodeSetMaterial")
    mat_s.inputs["Material"].default_value = splat_material(created)
    L.new(blend.outputs["Geometry"], mat_s.inputs["Geometry"])
    # points
    pts = N.new("GeometryNodeMeshToPoints")
    L.new(kept, pts.inputs["Mesh"])
    mean_scale = math("DOT_PRODUCT", scale, (1 / 3, 1 / 3, 1 / 3), True)
    L.new(math("MULTIPLY", mean_scale, gi.outputs["Size"]), pts.inputs["Radius"])
    mat_p = N.new("GeometryNodeSetMaterial")
    mat_p.inputs["Material"].default_value = emission_material(
        MAT_POINTS, created, (0.7, 0.7, 0.7), "display_color", "GEOMETRY", "opacity")
    L.new(pts.outputs["Points"], mat_p.inputs["Geometry"])
    mat_r.inputs["Material"].default_value = mat_p.inputs["Material"].default_value
    shown = switch(gi.outputs["Ellipsoids"], mat_p.outputs["Geometry"], solid)
    L.new(switch(gi.outputs["Splats"], shown, mat_s.outputs["Geometry"]), go.inputs["Geometry"])
    return ng


def _put_first(socket, node):
    """Order a multi-input socket's links so that the one from ``node`` comes first (Python-made links are
    ordered by creation, newest first, in Blender 4.2-5.0; swap when a version orders them otherwise)."""
    links = list(socket.links)
    first = next(lk for lk in links if lk.from_node == node)
    if links[0] != first:
        links[0].swap_multi_input_sort_id(first)
    if list(socket.links)[0].from_node != node:
        raise RuntimeError("could not order the join's inputs (the Solid viewport's colour would be lost)")


def modifier_input(mod, name: str, value=None):
    """Get (or with ``value``, set) a geometry-nodes modifier input by its socket name."""
    item = next(i for i in mod.node_group.interface.items_tree if getattr(i, "in_out", "") == "INPUT" and i.name == name)
    if value is not None:
        mod[item.identifier] = value
    return mod[item.identifier]


def link(obj, collection):
    collection.objects.link(obj)
    return obj
