"""A screenshot of the blendslam panel in a real Blender window (Xvfb).

    DISPLAY=:98 blender SCENE.blend --python tests/real_blender_screenshot.py -- OUT.png

SCENE.blend is a scene the installed add-on imported a run into (tests/real_blender_import.py saves
one; opening a file also skips the splash screen). The 3D view's sidebar is opened on the blendslam
tab and framed on the map; once the window has drawn, the X screen is grabbed with ``xwd`` +
ImageMagick (``bpy.ops.screen.screenshot`` is black under Xvfb) and Blender quits. Prints one SHOT
line (what was set). Used by .ci/real-blender.
"""

import json
import subprocess
import sys

import addon_utils
import bpy

OUT = sys.argv[sys.argv.index("--") + 1:][0]
state = {"ticks": 0}


def _view3d():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                return window, area, next(r for r in area.regions if r.type == "WINDOW")
    return None, None, None


def arrange():
    addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
    window, area, region = _view3d()
    space = area.spaces[0]
    space.show_region_ui = True
    space.shading.type = "SOLID"
    for name in ("VERTEX", "ATTRIBUTE"):  # colour by attribute (the enum's name differs between versions)
        try:
            space.shading.color_type = name
            state["color_type"] = name
            break
        except TypeError:
            continue
    with bpy.context.temp_override(window=window, area=area, region=region):
        bpy.ops.view3d.view_all()
    return None


def tick():
    state["ticks"] += 1
    window, area, region = _view3d()
    ui = next(r for r in area.regions if r.type == "UI")
    try:
        ui.active_panel_category = "blendslam"
        state["tab"] = ui.active_panel_category
    except (AttributeError, TypeError, ValueError) as e:
        state["tab_error"] = str(e)
    area.tag_redraw()
    if state["ticks"] < 4:
        return 1.0
    subprocess.run(f"xwd -root -display :98 -silent | convert xwd:- {OUT}", shell=True, check=False)
    print("SHOT " + json.dumps({k: v for k, v in state.items()}))
    bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(arrange, first_interval=1.0)
bpy.app.timers.register(tick, first_interval=2.5)
