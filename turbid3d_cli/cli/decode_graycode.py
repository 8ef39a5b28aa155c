"""`turbid3d decode-graycode` (not built yet)."""

from .options import not_built

command = not_built("decode-graycode", 3)
