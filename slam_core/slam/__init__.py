"""Pieces both SLAM systems share: the typed base config, the run-folder writer, point helpers."""
