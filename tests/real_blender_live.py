"""Run SLAM from the panel in a real Blender window (Xvfb) with the live view on, screenshotting the
viewport while the run goes on and after it ends.

    DISPLAY=:98 blender SCENE.blend --python tests/real_blender_live.py -- SEQUENCE RUN_OUT SHOT_PREFIX

(any .blend: opening a file skips the splash screen; its objects are removed first)

Prints one LIVE line: how many live snapshots were seen in the scene before the final import, and
the operator's last status. Used by .ci/real-blender.
"""

import json
import subprocess
import sys

import addon_utils
import bpy

SEQ, RUN, SHOT = sys.argv[sys.argv.index("--") + 1:][:3]
state = {"ticks": 0, "live_seen": 0, "live_keys": [], "started": False, "shots": []}


def _view3d():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                return window, area, next(r for r in area.regions if r.type == "WINDOW")
    return None, None, None


def _shot(tag):
    path = f"{SHOT}-{tag}.png"
    subprocess.run(f"xwd -root -display :98 -silent | convert xwd:- {path}", shell=True, check=False)
    state["shots"].append(path)


def start():
    addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    s = bpy.context.scene.blendslam
    s.system, s.sequence, s.run_out, s.live_every = "s3po", SEQ, RUN, 2
    window, area, region = _view3d()
    area.spaces[0].show_region_ui = True
    with bpy.context.temp_override(window=window, area=area, region=region):
        state["result"] = sorted(bpy.ops.blendslam.run_slam("INVOKE_DEFAULT"))  # the modal path, as the button
    state["started"] = True
    return None


def tick():
    state["ticks"] += 1
    wm = bpy.context.window_manager
    live = {o.get("blendslam_run") for o in bpy.data.objects if str(o.get("blendslam_run", "")).endswith("/live")}
    if live:
        state["live_seen"] += 1
        state["live_keys"] = sorted(live)
        if state["live_seen"] == 3:
            window, area, region = _view3d()
            with bpy.context.temp_override(window=window, area=area, region=region):
                bpy.ops.view3d.view_all()
            return 1.5
        if state["live_seen"] == 4:
            _shot("during")
    if state["started"] and not wm.blendslam_running and state["ticks"] > 5:
        state["status"] = wm.blendslam_status
        state["final_parts"] = sorted({o.get("blendslam_part") for o in bpy.data.objects if o.get("blendslam_part")})
        window, area, region = _view3d()
        with bpy.context.temp_override(window=window, area=area, region=region):
            bpy.ops.view3d.view_all()
        bpy.app.timers.register(finish, first_interval=1.5)
        return None
    if state["ticks"] > 600:
        state["status"] = "timed out: " + wm.blendslam_status
        bpy.app.timers.register(finish, first_interval=0.1)
        return None
    return 0.5


def finish():
    _shot("after")
    state["live_left"] = sum(str(o.get("blendslam_run", "")).endswith("/live") for o in bpy.data.objects)
    print("LIVE " + json.dumps(state))
    bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(start, first_interval=1.0)
bpy.app.timers.register(tick, first_interval=2.0)
