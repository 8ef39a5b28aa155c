"""Readers and writers: TIFF stacks, HDF5 artifacts, PLY, calibration and capture YAML.

No algorithms live here. Every writer is atomic: it writes a temporary file beside
the target and renames it into place only when complete.
"""
