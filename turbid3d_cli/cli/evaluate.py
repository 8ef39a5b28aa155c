"""`turbid3d evaluate` (not built yet)."""

from .options import not_built

command = not_built("evaluate", 4)
