"""`turbid3d triangulate` (not built yet)."""

from .options import not_built

command = not_built("triangulate", 4)
