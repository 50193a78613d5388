"""Splats in a Blender binary: a Cycles render through the imported camera against the core's render.

    blender -b SCENE.blend --python tests/real_blender_splats.py -- OUT.png FRAME      (in Blender: render)
    python tests/real_blender_splats.py --compare OUT.png RUN SEQUENCE FRAME           (the core: PSNR)

SCENE.blend is a scene the installed add-on imported a run into (tests/real_blender_import.py). Inside
Blender the map is switched to splats with the add-on's own ``use_splats`` (the falloff material, sRGB
blending, Cycles set up as the core renders), everything else hidden from the render, the world black,
and frame FRAME rendered through the run's camera (the trajectory is imported unaligned-or-aligned: the
map and camera share one parent, so the view is the estimate's). ``--compare`` renders map.ply with
slam_core.raster at that frame's estimated pose and prints one PARITY line with the PSNR. Used by
.ci/real-blender (Blender 4.3.2, Python 3.13, numpy 2).
"""

import json
import sys


def render(out_png: str, frame: int) -> int:
    import addon_utils
    import bpy

    addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
    from bl_ext.user_default.blendslam.importers import use_splats

    scene = bpy.context.scene
    mp = next(o for o in bpy.data.objects if o.get("blendslam_part") == "map")
    cam = next(o for o in bpy.data.objects if o.get("blendslam_part") == "trajectory" and o.type == "CAMERA")
    for o in scene.objects:
        o.hide_render = o is not mp
    use_splats(mp, scene)
    scene.camera = cam
    scene.cycles.samples, scene.cycles.use_denoising = 32, False
    scene.render.film_transparent = False
    scene.render.image_settings.file_format, scene.render.image_settings.color_mode = "PNG", "RGB"
    world = scene.world or bpy.data.worlds.new("black")
    scene.world = world
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
    scene.frame_set(frame)
    scene.render.filepath = out_png
    bpy.ops.render.render(write_still=True)
    print("RENDER " + json.dumps({"blender": bpy.app.version_string, "frame": frame, "png": out_png,
                                  "size": [scene.render.resolution_x, scene.render.resolution_y]}))
    return 0


def compare(png: str, run: str, seq: str, frame: int) -> int:
    from pathlib import Path

    import numpy as np
    import torch

    from slam_core.data import open_sequence
    from slam_core.gaussians import GaussianMap
    from slam_core.io.images import read_png
    from slam_core.io.tum import read_tum
    from slam_core.metrics.geometry import psnr

    s = open_sequence(seq)
    stamps, T = read_tum(Path(run) / "trajectory.txt")
    k = int(np.argmin(np.abs(stamps - s.timestamps()[frame])))
    core = GaussianMap.load_ply(Path(run) / "map.ply").render(s.camera, torch.from_numpy(T[k]).float())
    img = read_png(png).astype(np.float64) / 255.0
    p = psnr(img, core.color.clamp(0, 1).numpy())
    print("PARITY " + json.dumps({"frame": frame, "psnr": p}))
    return 0 if p > 25 else 1


if __name__ == "__main__":
    if "--compare" in sys.argv:
        a = sys.argv[sys.argv.index("--compare") + 1:]
        sys.exit(compare(a[0], a[1], a[2], int(a[3])))
    a = sys.argv[sys.argv.index("--") + 1:]
    sys.exit(render(a[0], int(a[1])))
