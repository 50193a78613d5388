"""File formats at the edges: TUM trajectories, OpenEXR, PLY, PNG images, atomic writes."""
