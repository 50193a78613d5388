"""Build a run in the scene from a checked bundle: the map, the trajectory, the ground truth.

Layout (``<run>`` is the run folder's name)::

    collection "blendslam <run>"
      empty  "<run>"              matrix_world = the run's Sim(3) alignment estimate -> ground-truth world
        mesh   "<run> map"        one vertex per Gaussian + attributes, geometry-nodes modifier
        curve  "<run> path"       the estimated camera path
        mesh   "<run> keyframes"  a frustum per keyframe (wireframe)
        camera "<run> camera"     animated along the estimate: Blender frame i = sequence frame i
    collection "<run> ground truth"   (world coordinates)
        curve  "<run> ground-truth path",  points "<run> scene points" (scene_points.ply)

The map, path, frustums and camera share one parent, so whatever the alignment, the imported camera
sees the imported map exactly as the SLAM system's camera did. Every function builds into a
``Created`` tracker; ``import_run`` undoes everything on any failure (nothing half-imported) and
replaces a previous import of the same run's parts only once the new ones are complete.
"""

from __future__ import annotations

import json

import bpy
import numpy as np

from .build import (Created, emission_material, gaussian_node_group, link, modifier_input, points_mesh, rgba,
                    set_attribute, srgb_to_linear)
from .bundle import Bundle

RUN_KEY, PART_KEY = "blendslam_run", "blendslam_part"
ESTIMATE_COLOR, GT_COLOR = (1.0, 0.35, 0.05), (0.1, 0.85, 0.25)
ELLIPSOID_LIMIT = 500_000  # above this many Gaussians the map starts in points mode
SOLID_COLOUR_VERTS = 6_000_000  # Solid Colours realizes the ellipsoids: on while that is at most this many vertices


class ImportFailure(Exception):
    """Input the importer cannot use (one line for the operator's report)."""


def _tag(block, run: str, part: str):
    block[RUN_KEY], block[PART_KEY] = run, part
    return block


def _collection(name: str, parent, run: str, created: Created):
    coll = next((c for c in parent.children if c.get(RUN_KEY) == run and c.name.startswith(name)), None)
    if coll is None:
        coll = created.add(bpy.data.collections.new(name))
        coll[RUN_KEY] = run
        parent.children.link(coll)
    return coll


def _root(b: Bundle, coll, run: str, align: bool, created: Created):
    root = next((o for o in coll.objects if o.get(PART_KEY) == "root"), None)
    if root is None:
        root = link(_tag(created.add(bpy.data.objects.new(b.name, None)), run, "root"), coll)
        root.empty_display_type, root.empty_display_size = "ARROWS", 0.2
    from mathutils import Matrix

    root.matrix_world = Matrix((b.alignment if align else np.eye(4)).tolist())
    root["blendslam_aligned"] = bool(align)
    return root


def _child(obj, root):
    obj.parent = root
    return obj


def _extent(points: np.ndarray) -> float:
    return float(np.ptp(points, axis=0).max()) if len(points) > 1 else 1.0


def import_map(b: Bundle, root, coll, run: str, created: Created, ellipsoids: bool | None = None,
               size: float = 1.5):
    """The Gaussians as a mesh (one vertex each) with point attributes ``scale``, ``rotation``
    (quaternion w first), ``color`` / ``display_color`` (linear RGBA), ``opacity``, ``class_id``,
    drawn by the geometry-nodes group."""
    mesh = points_mesh(f"{b.name} map", b.means, created)
    set_attribute(mesh, "scale", "FLOAT_VECTOR", b.scales)
    set_attribute(mesh, "rotation", "QUATERNION", b.rotations)
    col = rgba(srgb_to_linear(b.colors))
    set_attribute(mesh, "color", "FLOAT_COLOR", col)
    set_attribute(mesh, "display_color", "FLOAT_COLOR", col)
    set_attribute(mesh, "opacity", "FLOAT", b.opacities)
    set_attribute(mesh, "class_id", "INT", b.class_ids)
    if b.has("sky"):  # S3PO-GS' sky Gaussians (the node group's Hide Sky drops them)
        set_attribute(mesh, "sky", "INT", np.asarray(b.sky, np.int32))
    mesh.update()
    obj = _child(link(_tag(created.add(bpy.data.objects.new(mesh.name, mesh)), run, "map"), coll), root)
    obj["blendslam_class_names"] = json.dumps(b.info.get("class_names", {}))
    mod = obj.modifiers.new("Gaussians", "NODES")
    mod.node_group = gaussian_node_group(created)
    modifier_input(mod, "Ellipsoids", bool(b.n <= ELLIPSOID_LIMIT if ellipsoids is None else ellipsoids))
    modifier_input(mod, "Size", float(size))
    detail = 2 if b.n <= 200_000 else 1
    modifier_input(mod, "Detail", detail)
    ico_verts = 10 * 4 ** (detail - 1) + 2  # the Ico Sphere node's vertices at that many subdivisions
    modifier_input(mod, "Solid Colours", b.n * ico_verts <= SOLID_COLOUR_VERTS)
    return obj


def use_splats(obj, scene=None, srgb_blending: bool = True) -> None:
    """Draw map ``obj`` as splats (the Gaussian falloff material, ellipsoids to 3 sigma) and, with ``scene``,
    set up Cycles so that a render through the imported camera is composited as the core composites:
    enough transparent bounces, no other bounces, a 1-pixel box filter, and with ``srgb_blending`` the
    view transform Raw over sRGB-encoded colours (3DGS blends display-referred colours); without it the
    Standard view transform over linear colours. Measured: benchmarks/splat_parity.py."""
    mod = obj.modifiers["Gaussians"]
    modifier_input(mod, "Ellipsoids", True)
    modifier_input(mod, "Splats", True)
    modifier_input(mod, "sRGB Blending", bool(srgb_blending))
    obj.update_tag()
    if scene is None:
        return
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.transparent_max_bounces = max(c.transparent_max_bounces, 256)
    c.max_bounces = c.diffuse_bounces = c.glossy_bounces = c.transmission_bounces = 0
    c.pixel_filter_type, c.filter_width = "BOX", 1.0
    scene.view_settings.view_transform = "Raw" if srgb_blending else "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0


def show_solid_colours(screen) -> int:
    """Solid shading's colour = the active colour attribute (each Gaussian's), in every 3D view of ``screen``."""
    n = 0
    for area in getattr(screen, "areas", ()):
        if area.type == "VIEW_3D":
            shading = area.spaces.active.shading
            for name in ("VERTEX", "ATTRIBUTE"):  # the UI's "Attribute" (its identifier differs between versions)
                try:
                    shading.color_type = name
                    n += 1
                    break
                except TypeError:
                    continue
    return n


def _path_curve(name: str, points: np.ndarray, color, radius: float, created: Created):
    cu = created.add(bpy.data.curves.new(name, "CURVE"))
    cu.dimensions = "3D"
    cu.bevel_depth, cu.bevel_resolution = radius, 2
    spl = cu.splines.new("POLY")
    spl.points.add(len(points) - 1)
    co = np.ones((len(points), 4), np.float32)
    co[:, :3] = points
    spl.points.foreach_set("co", co.ravel())
    cu.materials.append(emission_material(f"blendslam {name.split(' ', 1)[-1]}", created, color))
    return created.add(bpy.data.objects.new(name, cu))


def _frustum_object(name: str, frustums: np.ndarray, color, thickness: float, created: Created):
    """One mesh with four side triangles per keyframe (apex + image corners), drawn as a wireframe."""
    k = len(frustums)
    base = (5 * np.arange(k))[:, None, None]
    tri = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    faces = (base + tri[None]).reshape(-1, 3)
    mesh = created.add(bpy.data.meshes.new(name))
    mesh.from_pydata(frustums.reshape(-1, 3).tolist(), [], faces.tolist())
    mesh.materials.append(emission_material("blendslam keyframes", created, color))
    obj = created.add(bpy.data.objects.new(name, mesh))
    wf = obj.modifiers.new("Wireframe", "WIREFRAME")
    wf.thickness, wf.use_replace, wf.use_even_offset = thickness, True, False
    return obj


def _fcurves(obj, created: Created):
    """The F-curve collection of a new action on ``obj`` (Blender >= 4.4: layered action + slot)."""
    act = created.add(bpy.data.actions.new(f"{obj.name} action"))
    ad = obj.animation_data_create()
    ad.action = act
    if not hasattr(act, "layers"):  # Blender 4.2 / 4.3
        return act.fcurves
    slot = act.slots.new(id_type="OBJECT", name=obj.name)
    ad.action_slot = slot
    strip = act.layers.new("Layer").strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True).fcurves


def animate_matrices(obj, frames: np.ndarray, matrices: np.ndarray, created: Created) -> None:
    """Key ``obj``'s location and rotation (quaternion) to ``matrices`` [F, 4, 4] at ``frames`` [F],
    linear between keys; one ``foreach_set`` per channel."""
    from mathutils import Matrix

    obj.rotation_mode = "QUATERNION"
    q = np.array([list(Matrix(M.tolist()).to_quaternion()) for M in matrices])
    for i in range(1, len(q)):  # the shorter way round between keys
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    values = {("location", i): matrices[:, i, 3] for i in range(3)}
    values.update({("rotation_quaternion", i): q[:, i] for i in range(4)})
    fcs = _fcurves(obj, created)
    f = np.asarray(frames, np.float32)
    for (path, idx), v in values.items():
        fc = fcs.new(path, index=idx)
        fc.keyframe_points.add(len(f))
        fc.keyframe_points.foreach_set("co", np.stack([f, v.astype(np.float32)], 1).ravel())
        fc.keyframe_points.foreach_set("interpolation", [1] * len(f))  # LINEAR
        fc.update()
    obj.matrix_world = Matrix(matrices[0].tolist())


def camera_data(name: str, cam: dict, created: Created):
    """A Blender camera whose projection equals the sequence's pinhole K (settings from the core)."""
    cd = created.add(bpy.data.cameras.new(name))
    cd.sensor_fit, cd.sensor_width, cd.lens = "HORIZONTAL", cam["sensor_width"], cam["lens"]
    cd.shift_x, cd.shift_y = cam["shift_x"], cam["shift_y"]
    cd.clip_start, cd.clip_end = 0.01, 1000.0
    return cd


def import_trajectory(b: Bundle, root, coll, run: str, created: Created, scene, set_active: bool = True) -> list:
    """Estimated path, keyframe frustums and the animated camera (children of ``root``)."""
    if len(b.frame_ids) == 0:
        raise ImportFailure(f"{b.info.get('run', b.name)}: the run has no trajectory")
    cam = b.info.get("camera")
    if not cam:
        raise ImportFailure(f"{b.info.get('run', b.name)}: no camera intrinsics: the run's sequence was not found "
                            "(set the sequence folder)")
    P = b.camera_matrix_world[:, :3, 3]
    radius = float(np.clip(0.004 * _extent(P), 0.002, 0.2))
    objs = []
    if len(P) > 1:
        objs.append(_path_curve(f"{b.name} path", P, ESTIMATE_COLOR, radius, created))
    if len(b.frustums):
        objs.append(_frustum_object(f"{b.name} keyframes", b.frustums, ESTIMATE_COLOR, 0.5 * radius, created))
    co = created.add(bpy.data.objects.new(f"{b.name} camera", camera_data(f"{b.name} camera", cam, created)))
    animate_matrices(co, b.frame_ids, b.camera_matrix_world, created)
    co["blendslam_intrinsics"] = json.dumps(cam)
    objs.append(co)
    for o in objs:
        _child(link(_tag(o, run, "trajectory"), coll), root)
    scene.frame_start, scene.frame_end = int(b.frame_ids.min()), int(b.frame_ids.max())
    if b.info.get("fps"):
        scene.render.fps, scene.render.fps_base = max(1, round(b.info["fps"])), 1.0
    if set_active:
        scene.camera = co
        scene.render.resolution_x, scene.render.resolution_y = cam["width"], cam["height"]
        scene.render.resolution_percentage = 100
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    return objs


def import_ground_truth(b: Bundle, coll, run: str, created: Created, scene_points: bool = True) -> list:
    """The ground-truth path and (when the bundle has them) the true surface samples, in world coordinates."""
    objs = []
    if len(b.gt_positions) > 1:
        radius = float(np.clip(0.004 * _extent(b.gt_positions), 0.002, 0.2))
        objs.append(_tag(_path_curve(f"{b.name} ground-truth path", b.gt_positions, GT_COLOR, radius, created),
                         run, "gt"))
    if scene_points and b.has("scene_points") and len(b.scene_points):
        n = len(b.scene_points)
        mesh = points_mesh(f"{b.name} scene points", b.scene_points, created)
        r = 0.8 * float(b.info.get("scene_point_spacing") or 0.02)  # radius: neighbouring discs overlap
        set_attribute(mesh, "scale", "FLOAT_VECTOR", np.full((n, 3), r, np.float32))
        set_attribute(mesh, "rotation", "QUATERNION", np.tile(np.float32([1, 0, 0, 0]), (n, 1)))
        col = rgba(srgb_to_linear(b.scene_colors.astype(np.float32) / 255.0))
        set_attribute(mesh, "color", "FLOAT_COLOR", col)
        set_attribute(mesh, "display_color", "FLOAT_COLOR", col)
        set_attribute(mesh, "opacity", "FLOAT", np.ones(n, np.float32))
        mesh.update()
        obj = _tag(created.add(bpy.data.objects.new(mesh.name, mesh)), run, "scene")
        mod = obj.modifiers.new("Points", "NODES")
        mod.node_group = gaussian_node_group(created)
        modifier_input(mod, "Ellipsoids", False)
        modifier_input(mod, "Size", 1.0)
        objs.append(obj)
    for o in objs:
        link(o, coll)
    return objs


def _remove_objects(objs) -> None:
    """Delete objects of an older import, with their data and actions."""
    for o in objs:
        data = o.data
        if o.animation_data and o.animation_data.action:
            bpy.data.actions.remove(o.animation_data.action)
        bpy.data.objects.remove(o)
        for name in ("meshes", "curves", "cameras"):
            coll = getattr(bpy.data, name)
            if data is not None and data.users == 0 and data.name in coll and coll[data.name] == data:
                coll.remove(data)
                break


def import_run(b: Bundle, scene=None, parts=("map", "trajectory", "gt"), align: bool = True,
               ellipsoids: bool | None = None, size: float = 1.5, set_camera: bool = True) -> dict:
    """Import ``parts`` of the run (map, trajectory, gt, scene) into ``scene``; all or nothing.

    ``align``: place the estimate in the ground-truth world by the run's Sim(3) (when it has one).
    Returns {"objects": {part: [names]}, "messages": [...]} for the operator's report.
    """
    scene = scene or bpy.context.scene
    run = b.info.get("run") or b.source
    messages = list(b.info.get("messages", []))
    has_gt = bool(b.info.get("has_gt"))
    planned = {p for p in ("map", "trajectory") if p in parts}
    planned |= ({"gt"} if has_gt and ("gt" in parts or "scene" in parts) else set())
    planned |= ({"scene"} if has_gt and "scene" in parts else set())
    # an earlier import of these parts steps aside (renamed) until the new one is complete
    old = [o for o in bpy.data.objects if o.get(RUN_KEY) == run and o.get(PART_KEY) in planned]
    old_names = [(o, o.name, o.data.name if o.data is not None else None) for o in old]
    for o, name, data in old_names:
        o.name = f"{name} (replaced)"
        if data is not None:
            o.data.name = f"{data} (replaced)"
    created = Created()
    made = {}
    try:
        if "trajectory" in parts and len(b.frame_ids) and not b.info.get("camera"):
            raise ImportFailure(f"{run}: no camera intrinsics: the run's sequence was not found (set the sequence folder)")
        aligned = align and has_gt and len(b.frame_ids) > 0
        coll = _collection(f"blendslam {b.name}", scene.collection, run, created)
        root = _root(b, coll, run, aligned, created)
        if "map" in parts:
            made["map"] = [import_map(b, root, coll, run, created, ellipsoids, size)]
        if "trajectory" in parts:
            made["trajectory"] = import_trajectory(b, root, coll, run, created, scene, set_camera)
        if "gt" in planned:
            gcoll = _collection(f"{b.name} ground truth", coll, run, created)
            made["gt"] = import_ground_truth(b, gcoll, run, created, scene_points="scene" in parts)
        elif "gt" in parts:
            messages.append("the sequence has no ground truth: no ground-truth path imported")
    except Exception:
        created.undo()
        for o, name, data in old_names:
            o.name = name
            if data is not None:
                o.data.name = data
        raise
    _remove_objects(old)
    return {"objects": {k: [o.name for o in v] for k, v in made.items()}, "messages": messages, "aligned": aligned,
            "root": root.name}


def set_world_cut(obj, height: float, normal=(0.0, 0.0, 1.0)) -> None:
    """Cut away the Gaussians / points of ``obj`` beyond the world plane dot(x, normal) = height
    (e.g. a room's ceiling), whatever the object's (alignment) transform: the node group's cut is
    in object coordinates, dot(x_local, A^T n) > height - dot(t, n) for matrix_world = [A | t]."""
    bpy.context.view_layer.update()
    M = np.array(obj.matrix_world)
    n = np.asarray(normal, float)
    mod = next(m for m in obj.modifiers if m.type == "NODES")
    modifier_input(mod, "Cut Normal", tuple(float(x) for x in M[:3, :3].T @ n))
    modifier_input(mod, "Cut Height", float(height - M[:3, 3] @ n))


def remove_run(run: str) -> int:
    """Delete every object (and then-empty collection) an import of ``run`` made; returns how many objects."""
    objs = [o for o in bpy.data.objects if o.get(RUN_KEY) == run]
    _remove_objects(objs)
    for coll in [c for c in bpy.data.collections if c.get(RUN_KEY) == run]:
        if not coll.objects and not coll.children:
            bpy.data.collections.remove(coll)
    return len(objs)


def run_objects(run: str, part: str) -> list:
    return [o for o in bpy.data.objects if o.get(RUN_KEY) == run and o.get(PART_KEY) == part]
