"""blendslam for Blender: generate sequences, run SLAM, import maps and trajectories, query the map.

Only numpy and bpy are imported at module level (here and in every module of this package); the
blendslam core runs in a subprocess with the interpreter set in the preferences (see README.md).
"""

import bpy

from . import ops, panel, prefs, props

_CLASSES = (*prefs.classes, *props.classes, *ops.classes, *panel.classes)


def register():
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    props.register_props()
    bpy.types.TOPBAR_MT_file_import.append(ops.menu_import)
    bpy.types.TOPBAR_MT_file_export.append(ops.menu_export)


def unregister():
    from . import jobs

    if jobs.current is not None:
        jobs.current.cancel()
        jobs.current = None
    bpy.types.TOPBAR_MT_file_import.remove(ops.menu_import)
    bpy.types.TOPBAR_MT_file_export.remove(ops.menu_export)
    props.unregister_props()
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
