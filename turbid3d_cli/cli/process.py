"""`turbid3d process RIG CAPTURE CALIBRATION -o DIR`: scan, triangulate, crosscheck."""

import click

from . import crosscheck as crosscheck_cli
from . import scan as scan_cli
from . import triangulate as triangulate_cli
from .options import output_dir_option, reporter, rig_argument


@click.command("process")
@rig_argument
@click.argument("capture", type=click.Path(exists=True))
@click.argument("calibration", type=click.Path(exists=True, dir_okay=False))
@output_dir_option
@crosscheck_cli.crosscheck_options
@click.pass_context
def command(ctx, rig, capture, calibration, output, t_mode, t_mm, radius, fuse):
    """scan -> triangulate -> crosscheck of one line-sweep capture in one process: the
    same artifacts as the three commands (DIR/peaks.h5, points.h5, crosscheck.h5 and the
    crosscheck's PLYs and class map, each with its own provenance), without starting
    Python three times. The rig's processing settings apply to every stage."""
    from ..stages import process

    s = process.run(rig, capture, calibration, output,
                    crosscheck_cli.options_of(t_mode, t_mm, radius, fuse),
                    reporter=reporter(ctx))
    scan_cli.echo_summary(s["scan"])
    triangulate_cli.echo_summary(s["triangulate"])
    crosscheck_cli.echo_summary(s["crosscheck"])
    sec = s["seconds"]
    click.echo("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in sec.items()))
