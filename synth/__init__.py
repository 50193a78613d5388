"""synth: procedural indoor rooms and outdoor streets rendered in Blender as labelled sequences.

The layouts, materials and trajectories are pure numpy (``synth.layout_*``, ``synth.trajectory``);
only ``synth.blender`` touches ``bpy``. Public entry point: :func:`synth.api.generate`.
"""

__version__ = "0.1.0"
