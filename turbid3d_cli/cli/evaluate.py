"""`turbid3d evaluate RIG CROSSCHECK.h5... -o DIR [--reference CLEAR.h5]`"""

import click

from .options import output_dir_option, reporter, rig_argument


@click.command("evaluate")
@rig_argument
@click.argument("crosschecks", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False))
@output_dir_option
@click.option("--reference", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Cross-check of a clear-water capture of the same scene, processed by the "
                   "same pipeline: labels from it (the paper's protocol), besides the "
                   "simulator's truth when the captures carry one.")
@click.pass_context
def command(ctx, rig, crosschecks, output, reference):
    """Compare the cross-check with the amplitude baseline (swept: ROC) and a statistical
    outlier filter: FPR, FNR, wrong-depth rate, depth error and plane precision per NTU.
    Prints the Table 3 analogue; writes metrics.json, metrics.csv, table.txt,
    evaluation.h5 and figures/ into the output folder."""
    from ..stages import evaluate

    table, _ = evaluate.run(rig, crosschecks, output, reference=reference,
                            reporter=reporter(ctx))
    click.echo(table.rstrip())
    click.echo(f"metrics -> {output}/metrics.json, {output}/metrics.csv; figures -> "
               f"{output}/figures/")
