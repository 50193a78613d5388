"""``blendslam blender import``: a run (and its ground truth) as a .blend, and a preview PNG, without a window.

Runs in blendslam's own interpreter with the bpy module: the run is turned into a bundle in memory
(``blendslam.blender_bundle``, the core side) and built by the add-on's own importers
(``blender_addon.importers``), so the headless scene is exactly what the panel builds.

The preview: an overview camera (placed in OpenCV axes and converted by the one conversion
function) renders the reconstruction, its keyframes and both paths with Cycles; with a generated
sequence a second panel beside it shows the ground-truth scene (``scene_points.ply``, the true
surface samples) from the same viewpoint. Indoor rooms are cut open above the camera path so the
ceiling does not hide the room.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

from slam_core.errors import BlendslamError
from slam_core.geometry.poses import transform_points


def overview_pose(points: np.ndarray, hfov_deg: float, aspect: float, azimuth_deg: float = -35.0,
                  elevation_deg: float = 55.0) -> tuple[np.ndarray, float]:
    """T_world_cam (OpenCV) of a camera looking down at ``points`` [N, 3] so they fit, and its distance."""
    from slam_core.geometry.poses import make_pose
    from slam_core.geometry.rotations import look_at_rotation

    lo, hi = np.percentile(points, 2, axis=0), np.percentile(points, 98, axis=0)
    centre, radius = 0.5 * (lo + hi), max(0.5 * float(np.linalg.norm(hi - lo)), 0.2)
    half = math.radians(hfov_deg) / 2
    half_v = math.atan(math.tan(half) / aspect)
    dist = 1.05 * radius / math.sin(min(half, half_v))
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    eye = centre + dist * np.array([math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el)])
    return make_pose(look_at_rotation(eye, centre), eye), dist


def _render(scene, path: Path) -> np.ndarray:
    import bpy

    from slam_core.io.images import read_png

    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True, scene=scene.name)
    return read_png(path)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = img.copy()
    scale = max(0.4, img.shape[1] / 1400)
    cv2.putText(out, text, (10, int(28 * scale + 8)), cv2.FONT_HERSHEY_SIMPLEX, scale, (240, 240, 240), 1, cv2.LINE_AA)
    return out


def setup_render(scene, width: int, height: int, samples: int) -> None:
    scene.render.engine = "CYCLES"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 0
    scene.cycles.transparent_max_bounces = 16
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    import bpy

    world = scene.world or bpy.data.worlds.new("blendslam world")
    scene.world = world
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (0.02, 0.022, 0.026, 1.0)


def build_blend(run, out_blend, data=None, preview=None, resolution: tuple[int, int] = (800, 500), samples: int = 16,
                scene_points: bool = True, ellipsoids: bool | None = None) -> dict:
    """Import ``run`` into a fresh scene, optionally render ``preview``, save ``out_blend``."""
    import bpy
    from mathutils import Matrix

    from blender_addon.bundle import load_bundle
    from blender_addon.importers import camera_data, import_run, run_objects, set_world_cut
    from blendslam.blender_bundle import export_bundle
    from slam_core.geometry.conventions import blender_matrix_world_from_T_world_cam

    out_blend = Path(out_blend)
    if out_blend.suffix != ".blend":
        raise BlendslamError(f"{out_blend}: the scene file must end in .blend")
    b = load_bundle(export_bundle(run, data, scene_points=scene_points))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    res = import_run(b, scene, parts=("map", "trajectory", "gt", "scene"), ellipsoids=ellipsoids)
    runkey = b.info["run"]
    bpy.context.view_layer.update()
    gt_pts = run_objects(runkey, "scene")
    if b.info.get("kind") == "indoor" and b.info.get("has_gt") and len(b.gt_positions):
        cut = float(b.gt_positions[:, 2].max()) + 0.3  # open the room above the camera path
        for o in run_objects(runkey, "map") + gt_pts:
            set_world_cut(o, cut)
    res["preview"] = None
    if preview is not None:
        preview = Path(preview)
        W, H = resolution
        panels = 2 if gt_pts else 1
        w = W // panels
        # frame the reconstruction and its path (in the world they were imported into)
        M = np.array(run_objects(runkey, "map")[0].matrix_world)
        solid = ~(np.asarray(b.sky) != 0) if b.has("sky") else np.ones(b.n, bool)  # the sky neither framed nor drawn
        est = np.concatenate([b.means[solid].astype(np.float64), b.camera_matrix_world[:, :3, 3]])
        if b.has("sky"):
            from blender_addon.build import modifier_input

            for o in run_objects(runkey, "map"):
                modifier_input(o.modifiers["Gaussians"], "Hide Sky", True)
        frame_pts = transform_points(M, est)
        if len(frame_pts) == 0:
            raise BlendslamError(f"{run}: nothing to render (no Gaussians, no trajectory)")
        hfov = 50.0
        T, dist = overview_pose(np.asarray(frame_pts, np.float64), hfov, w / H)
        cd = camera_data("preview camera", {"sensor_width": 36.0, "lens": 18.0 / math.tan(math.radians(hfov) / 2),
                                            "shift_x": 0.0, "shift_y": 0.0}, _NoTracker())
        cd.clip_end = 10 * dist
        cam = bpy.data.objects.new("preview camera", cd)
        scene.collection.objects.link(cam)
        cam.matrix_world = Matrix(blender_matrix_world_from_T_world_cam(T).tolist())
        keep_cam, keep_res = scene.camera, (scene.render.resolution_x, scene.render.resolution_y)
        setup_render(scene, w, H, samples)
        scene.camera = cam
        estimate = run_objects(runkey, "map") + run_objects(runkey, "trajectory")
        with tempfile.TemporaryDirectory() as tmp:
            for o in gt_pts:
                o.hide_render = True
            name = b.info.get("system") or "reconstruction"
            m = b.info.get("metrics", {})
            text = f"{name}: {b.n} Gaussians" + (f", ATE {100 * m['ate_rmse_m']:.1f} cm" if "ate_rmse_m" in m else "")
            imgs = [_label(_render(scene, Path(tmp) / "rec.png"), text)]
            if gt_pts:
                for o in estimate:
                    o.hide_render = True
                for o in gt_pts:
                    o.hide_render = False
                imgs.append(_label(_render(scene, Path(tmp) / "gt.png"), "ground truth (scene_points.ply)"))
                for o in estimate:
                    o.hide_render = False
        from slam_core.io.images import write_png

        from slam_core.io.atomic import write_atomic

        preview.parent.mkdir(parents=True, exist_ok=True)
        sheet = np.concatenate(imgs, 1)
        write_atomic(preview, lambda p: write_png(p, sheet))
        res["preview"] = str(preview)
        scene.camera = keep_cam
        scene.render.resolution_x, scene.render.resolution_y = keep_res
    out_blend.parent.mkdir(parents=True, exist_ok=True)
    from slam_core.io.atomic import write_atomic

    # under a temporary name, then renamed: never half a .blend at --out
    write_atomic(out_blend, lambda p: bpy.ops.wm.save_as_mainfile(filepath=str(Path(p).resolve()), check_existing=False))
    res["blend"] = str(out_blend)
    res["gaussians"] = b.n
    return res


class _NoTracker:
    """The preview camera is not part of an undoable import."""

    def add(self, block):
        return block


def print_summary(res: dict) -> None:
    for part, names in res["objects"].items():
        print(f"  {part:<11} {', '.join(names)}")
    for m in res["messages"]:
        print(f"  note: {m}")
    print(f"scene: {res['blend']}" + (f"\npreview: {res['preview']}" if res.get("preview") else ""))


def to_json(res: dict) -> str:
    return json.dumps(res)


def render_parity(run, data=None, frames: int = 3, samples: int = 32, scale: float = 1.0,
                  transparent_bounces: int = 256) -> dict:
    """Render the imported map through the imported camera with Cycles, with the map drawn as splats
    (the Gaussian falloff material) and as the default ellipsoids, and compare each with the core's own
    render of the map (``slam_core.raster``) at the same estimated pose: PSNR per frame.

    Frames: ``frames`` evenly spaced over the trajectory. Three draws: ``splats`` (``use_splats``: the
    falloff material, a 1-pixel box filter, sRGB blending under the view transform Raw), ``splats-linear``
    (the same blending linear colours, Standard view) and ``ellipsoids`` (the default draw, Standard). All
    on a black world (the core's background), no bounces but transparent ones, no denoising. The map, poses
    and sequence are the bundle's (``export_bundle``, as the add-on imports them); ``scale`` renders both at
    that fraction of the sequence's resolution (the core with a resized K).
    """
    import bpy
    import torch

    from blender_addon.build import modifier_input
    from blender_addon.bundle import load_bundle
    from blender_addon.importers import import_run, run_objects, use_splats
    from blendslam.blender_bundle import export_bundle
    from slam_core.gaussians import GaussianMap
    from slam_core.metrics.geometry import psnr

    run = Path(run)
    b = load_bundle(export_bundle(run, data))
    cam_info = b.info.get("camera")
    if not cam_info:
        raise BlendslamError(f"{run}: no camera intrinsics (the run's sequence was not found)")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    import_run(b, scene, parts=("map", "trajectory"), align=False)
    (obj,) = run_objects(b.info["run"], "map")
    for o in run_objects(b.info["run"], "trajectory"):  # the path and frustums would be in the picture
        o.hide_render = True
    mod = obj.modifiers["Gaussians"]
    modifier_input(mod, "Ellipsoids", True)
    modifier_input(mod, "Solid Colours", False)  # instances: Cycles renders them without realizing
    W, H = round(cam_info["width"] * scale), round(cam_info["height"] * scale)
    setup_render(scene, W, H, samples)
    scene.cycles.transparent_max_bounces = transparent_bounces
    scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    gm = GaussianMap.load_ply(run / "map.ply")
    from slam_core.data import open_sequence
    from slam_core.metrics.evaluate import evenly_spaced

    seq_cam = open_sequence(b.info["data"]).camera  # the sequence the bundle resolved (it has a camera)
    cam = seq_cam.resized(W, H) if (W, H) != (seq_cam.width, seq_cam.height) else seq_cam
    T_est, ids = np.asarray(b.T_world_cam), np.asarray(b.frame_ids)  # OpenCV axes, as in trajectory.txt
    pick = evenly_spaced(list(range(len(ids))), frames)  # evenly spaced, first and last included
    modes = (("splats", dict(splats=True, srgb=True)), ("splats-linear", dict(splats=True, srgb=False)),
             ("ellipsoids", dict(splats=False, srgb=False)))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in pick:
            core = gm.render(cam, torch.from_numpy(T_est[k]).float()).color.clamp(0, 1).numpy()
            scene.frame_set(int(ids[k]))
            row = {"frame": int(ids[k]), "core_image": core}
            for mode, o in modes:
                if o["splats"]:
                    use_splats(obj, scene, srgb_blending=o["srgb"])
                else:  # the default look: ellipsoids to Size sigma, constant opacity, Standard view
                    modifier_input(mod, "Splats", False)
                    scene.view_settings.view_transform = "Standard"
                    obj.update_tag()
                img = _render(scene, Path(tmp) / f"{mode}-{k}.png").astype(np.float64) / 255.0
                row[mode], row[f"{mode}_image"] = psnr(img, core), img
            rows.append(row)
    return {"run": str(run), "gaussians": b.n, "width": W, "height": H, "samples": samples, "frames": rows}
