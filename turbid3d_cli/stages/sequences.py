"""The sequences a rig config asks for (shared by patterns, simulate and the decoders)."""

from __future__ import annotations

from ..config import RigConfig
from ..core.patterns import graycode_sequence, line_sweep_sequence
from ..models import Sequence


def graycode_for(rig: RigConfig) -> Sequence:
    p = rig.projector
    return graycode_sequence(p.width, p.height, columns=rig.graycode.columns,
                             rows=rig.graycode.rows)


def line_sweep_for(rig: RigConfig) -> Sequence:
    p, ls = rig.projector, rig.line_sweep
    return line_sweep_sequence(p.width, p.height, width_px=ls.width_px, step_px=ls.step_px,
                               start_px=ls.start_px, stop_px=ls.stop_px,
                               lines_per_frame=ls.lines_per_frame, spacing_px=ls.spacing_px,
                               reverse=ls.reverse)
