"""`turbid3d crosscheck` (not built yet)."""

from .options import not_built

command = not_built("crosscheck", 4)
