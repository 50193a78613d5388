"""Run SLAM from the installed add-on, as the panel's button does, and print one RESULT line.

    python tests/addon_run_slam.py ADDON_ZIP SEQUENCE RUN_OUT [monoem|s3po]

The built extension zip is installed into the Blender user folder named by
$BLENDER_USER_RESOURCES (a scratch one in the tests), enabled, and ``blendslam.run_slam`` runs the
system in its subprocess (synchronously: background mode has no event loop), then imports the map
and trajectory. Used by tests/test_addon.py with an empty PATH and by .ci/fresh-machine with a PATH
holding only /usr/bin:/bin of a root without ninja: the rasterizer must load without a build tool.
Exit code 0 when the operator finished and the map was imported.
"""

import json
import os
import shutil
import sys

import bpy  # noqa: I001  (the bpy module provides addon_utils once imported)
import addon_utils


def main(argv):
    zip_path, seq, run_out = argv[:3]
    system = argv[3] if len(argv) > 3 else "monoem"
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
    s = bpy.context.scene.blendslam
    s.system, s.sequence, s.run_out = system, seq, run_out
    try:
        result, message = sorted(bpy.ops.blendslam.run_slam()), ""
    except RuntimeError as e:
        result, message = ["ERROR"], str(e).strip()
    parts = sorted(o.get("blendslam_part", "") for o in bpy.data.objects if o.get("blendslam_part"))
    out = {"result": result, "message": message, "parts": parts, "path": os.environ.get("PATH", ""),
           "ninja_on_path": shutil.which("ninja"), "cxx_on_path": shutil.which("c++") or shutil.which("g++"),
           "run_files": sorted(os.listdir(run_out)) if os.path.isdir(run_out) else []}
    print("RESULT " + json.dumps(out))
    return 0 if result == ["FINISHED"] and "map" in parts else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
