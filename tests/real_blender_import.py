"""Import a run through the installed add-on in a Blender binary and print one IMPORT line.

    blender -b --python tests/real_blender_import.py -- RUN_FOLDER OUT.blend [SEQUENCE]

Used by .ci/real-blender (Blender 4.3.2 in a Debian 13 root): the add-on installed with
``blender --command extension install-file`` is enabled, imports the run's map and trajectory (and
the ground truth) with its own operators, and the scene is saved. Exit code 0 when the map, the
trajectory (with its camera) and the ground truth are in the scene.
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
    if len(argv) > 2:  # the run's sequence where this Blender sees it (config.json names another path)
        s.sequence = argv[2]
    results = [sorted(bpy.ops.blendslam.import_map()), sorted(bpy.ops.blendslam.import_trajectory())]
    parts = sorted(o.get("blendslam_part", "") for o in bpy.data.objects if o.get("blendslam_part"))
    mp = next((o for o in bpy.data.objects if o.get("blendslam_part") == "map"), None)
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    names = sorted(o.name for o in bpy.data.objects if o.get("blendslam_part"))
    out = {"blender": bpy.app.version_string, "results": results, "objects": names,
           "map_vertices": len(mp.data.vertices) if mp else 0}
    print("IMPORT " + json.dumps(out))
    ok = all(r == ["FINISHED"] for r in results) and {"map", "trajectory", "gt"} <= set(parts)
    return 0 if ok and any(n.endswith(" camera") for n in names) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:]))
