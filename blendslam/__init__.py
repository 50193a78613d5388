"""The ``blendslam`` command: thin CLI over slam_core, synth and the Blender add-on."""
