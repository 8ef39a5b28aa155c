"""`patterns`: the projector images and their machine-readable sequence description."""

from __future__ import annotations

from pathlib import Path

from ..config import load_rig
from ..core.patterns import pattern_image
from ..io.images import write_png
from ..io.yamlio import write_yaml
from .common import QUIET, Reporter, provenance
from .sequences import graycode_for, line_sweep_for

SEQUENCE_FILE = "sequence.yaml"


def run(rig_path, output, *, which=("graycode", "line_sweep"), bits=8,
        reporter: Reporter = QUIET) -> dict:
    """Write <output>/<sequence>/NNNN.png and <output>/<sequence>/sequence.yaml.

    Returns {sequence name: frame count}.
    """
    rig = load_rig(rig_path)
    out = Path(output)
    made = {}
    builders = {"graycode": graycode_for, "line_sweep": line_sweep_for}
    for name in which:
        seq = builders[name](rig)
        folder = out / name
        n = len(seq)
        width = max(4, len(str(n - 1)))
        for i in reporter.progress(range(n), length=n, label=f"{name:<10}"):
            write_png(folder / f"{i:0{width}d}.png", pattern_image(seq, i, bits=bits))
        desc = {"sequence": seq.to_dict(), "images": f"{'0' * width}.png ... {n - 1:0{width}d}.png",
                "bit_depth": bits,
                "provenance": provenance("patterns", {"rig": rig.name, "bits": bits},
                                         [rig_path])}
        write_yaml(folder / SEQUENCE_FILE, desc, "# turbid3d projector sequence")
        made[name] = n
    return made
