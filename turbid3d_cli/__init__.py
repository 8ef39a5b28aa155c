"""turbid3d: verified structured-light 3D in turbid water (dual camera, central projector)."""

__version__ = "0.3.1"
