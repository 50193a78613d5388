"""Run a benchmark suite from the installed add-on, as the panel's Benchmark box does; print one
RESULT line.

    python tests/addon_bench.py ADDON_ZIP SUITE BENCH_OUT

The built extension zip is installed into the Blender user folder named by $BLENDER_USER_RESOURCES,
enabled, and ``blendslam.bench`` runs ``blendslam bench`` in its subprocess (synchronously:
background mode has no event loop); the report path it records and the operator's message come back.
"""

import json
import sys

import bpy  # noqa: I001  (the bpy module provides addon_utils once imported)
import addon_utils


def main(argv):
    zip_path, suite, out = argv[:3]
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    addon_utils.enable("bl_ext.user_default.blendslam", default_set=True)
    s = bpy.context.scene.blendslam
    s.bench_suite, s.bench_out, s.bench_workers = suite, out, 1
    try:
        result, message = sorted(bpy.ops.blendslam.bench()), ""
    except RuntimeError as e:
        result, message = ["ERROR"], str(e).strip()
    opened = sorted(bpy.ops.blendslam.open_report()) if s.bench_report else []
    print("RESULT " + json.dumps({"result": result, "message": message, "report": s.bench_report,
                                  "status": bpy.context.window_manager.blendslam_status, "open": opened}))
    return 0 if result == ["FINISHED"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
