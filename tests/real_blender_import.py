"""Import a run through the installed add-on in a Blender binary and print one IMPORT line.

    blender -b --python tests/real_blender_import.py -- RUN_FOLDER OUT.blend

Used by .ci/real-blender (Blender 4.3.2 in a Debian 13 root): the add-on installed with
``blender --command extension install-file`` is enabled, imports the run's map and trajectory (and
the ground truth) with its own operators, and the scene is saved. Exit code 0 when the map, the path
and the camera are in the scene.
"""

import json
import sys

import addon_utils
import bpy


def main(argv):
    run, blend = argv[:2]
    addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
    s = bpy.context.scene.blendslam
    s.run = run
    results = [sorted(bpy.ops.blendslam.import_map()), sorted(bpy.ops.blendslam.import_trajectory())]
    parts = sorted(o.get("blendslam_part", "") for o in bpy.data.objects if o.get("blendslam_part"))
    mp = next((o for o in bpy.data.objects if o.get("blendslam_part") == "map"), None)
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    out = {"blender": bpy.app.version_string, "results": results, "parts": parts,
           "map_vertices": len(mp.data.vertices) if mp else 0}
    print("IMPORT " + json.dumps(out))
    return 0 if all(r == ["FINISHED"] for r in results) and {"map", "path", "camera"} <= set(parts) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:]))
