"""A screenshot of the blendslam panel in a real Blender window (Xvfb).

    DISPLAY=:98 blender --python tests/real_blender_screenshot.py -- RUN_FOLDER OUT.png

The installed add-on is enabled, the run is imported with its operators, the 3D view's sidebar is
opened on the blendslam tab and framed on the map; once the window has drawn, the X screen is
grabbed with ``xwd`` + ImageMagick (``bpy.ops.screen.screenshot`` is black under Xvfb) and Blender
quits. Used by .ci/real-blender.
"""

import subprocess
import sys

import addon_utils
import bpy

RUN, OUT = sys.argv[sys.argv.index("--") + 1:][:2]
state = {"ticks": 0, "imported": False}


def _view3d():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                region = next(r for r in area.regions if r.type == "WINDOW")
                return window, area, region
    return None, None, None


def setup():
    addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
    for o in list(bpy.data.objects):  # the start-up cube, light and camera
        bpy.data.objects.remove(o)
    s = bpy.context.scene.blendslam
    s.run = RUN
    window, area, region = _view3d()
    area.spaces[0].show_region_ui = True
    ui = next(r for r in area.regions if r.type == "UI")
    try:
        ui.active_panel_category = "blendslam"
    except (AttributeError, TypeError):
        pass
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.blendslam.import_map()
        bpy.ops.blendslam.import_trajectory()
    return None


def tick():
    state["ticks"] += 1
    parts = {o.get("blendslam_part") for o in bpy.data.objects}
    if "map" in parts and not state["imported"]:
        state["imported"] = True
        window, area, region = _view3d()
        with bpy.context.temp_override(window=window, area=area, region=region):
            bpy.ops.view3d.view_all()
        return 2.0
    if state["imported"] or state["ticks"] > 120:
        subprocess.run(f"xwd -root -display :98 -silent | convert xwd:- {OUT}", shell=True, check=False)
        bpy.ops.wm.quit_blender()
        return None
    return 1.0


bpy.app.timers.register(setup, first_interval=1.0)
bpy.app.timers.register(tick, first_interval=3.0)
