"""blendslam core: cameras, poses, maps, datasets and metrics.

Pure numpy / torch / open3d / opencv. Never imports ``bpy``: everything Blender-specific lives
in ``synth`` and ``blender_addon``.
"""

from slam_core.errors import BlendslamError, DatasetError, FormatError

__version__ = "0.1.0"

__all__ = ["BlendslamError", "DatasetError", "FormatError", "__version__"]
