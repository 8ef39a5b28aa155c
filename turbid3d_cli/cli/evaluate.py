"""`turbid3d evaluate RIG CROSSCHECK.h5... -o DIR [--reference CLEAR.h5] [--label PATH=TEXT]
[--method NAME LABEL DEPTH]`"""

import os

import click

from ..errors import InputError
from .options import output_dir_option, reporter, rig_argument


def _label_pairs(ctx, param, values):
    """PATH=TEXT -> (PATH, TEXT): split at the first '=' whose left part is a file, so
    either a path or a label may hold one ('night 3 scan=01'); else at the last."""
    pairs = []
    for value in values:
        path, sep, text = value.rpartition("=")
        cuts = [i for i, c in enumerate(value) if c == "="]
        first = next((i for i in cuts if os.path.isfile(value[:i])), None)
        if first is not None:
            path, sep, text = value[:first], "=", value[first + 1:]
        if not sep or not path or not text.strip():
            raise InputError(f"--label {value!r}: expected PATH=TEXT, e.g. "
                             f"--label dive3/crosscheck.h5=dive3-0412 or "
                             f"--label ntu1.4/crosscheck.h5=1.4")
        pairs.append((path, text.strip()))
    return tuple(pairs)


@click.command("evaluate")
@rig_argument
@click.argument("crosschecks", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False))
@output_dir_option
@click.option("--reference", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Cross-check of a clear-water capture of the same scene, processed by the "
                   "same pipeline: labels from it (the paper's protocol), besides the "
                   "simulator's truth when the captures carry one.")
@click.option("--label", "labels", multiple=True, metavar="PATH=TEXT", callback=_label_pairs,
              help="Name the input PATH TEXT in the table, metrics and figure file names "
                   "(repeatable). A number is a turbidity in NTU (the rates-vs-NTU figure "
                   "uses it); other text (e.g. dive3-0412) is a name. Default: the NTU the "
                   "artifact records, else its file name. Inputs share a label only as t "
                   "modes of one capture.")
@click.option("--method", "methods", multiple=True, nargs=3,
              type=(str, str, click.Path(exists=True, dir_okay=False)),
              metavar="NAME LABEL DEPTH",
              help="Judge another method beside the built-in ones (repeatable): DEPTH is its "
                   "result for the input labelled LABEL, a depth map in camera 1's image "
                   "(rows x cols of a float TIFF, a .npy array or a 16-bit PNG): z in mm in "
                   "camera 1's frame, no point where it is not a positive number; or its "
                   "point cloud, a .ply of x y z in mm in camera 1's frame, each point put "
                   "at the pixel it projects to (the nearest where several fall in one). "
                   "Each pixel's point is its ray at that z.")
@click.pass_context
def command(ctx, rig, crosschecks, output, reference, labels, methods):
    """Compare the cross-check with the amplitude baseline (swept: ROC) and a statistical
    outlier filter: FPR, FNR, wrong-depth rate, depth error and plane precision per label
    (NTU, or a name given with --label). Prints the Table 3 analogue; writes metrics.json,
    metrics.csv, table.txt, evaluation.h5 and figures/ into the output folder."""
    from ..stages import evaluate

    table, _ = evaluate.run(rig, crosschecks, output, reference=reference, labels=labels,
                            other_methods=methods, reporter=reporter(ctx))
    click.echo(table.rstrip())
    click.echo(f"metrics -> {output}/metrics.json, {output}/metrics.csv; figures -> "
               f"{output}/figures/")
