"""Everything in synth that imports bpy. Import only from a process that has the bpy module or runs
inside Blender."""
