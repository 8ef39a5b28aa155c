"""`turbid3d calibrate` (not built yet)."""

from .options import not_built

command = not_built("calibrate", 3)
