"""`turbid3d simulate RIG SCENE -o OUT` (being built)."""

from .options import not_built

command = not_built("simulate", 2)
