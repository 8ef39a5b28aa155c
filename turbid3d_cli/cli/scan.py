"""`turbid3d scan` (not built yet)."""

from .options import not_built

command = not_built("scan", 4)
