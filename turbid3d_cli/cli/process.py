"""`turbid3d process RIG CAPTURE... CALIBRATION -o DIR`: scan, triangulate, crosscheck."""

import click

from . import crosscheck as crosscheck_cli
from . import scan as scan_cli
from . import triangulate as triangulate_cli
from .options import output_dir_option, reporter, rig_argument


@click.command("process")
@rig_argument
@click.argument("captures", metavar="CAPTURE...", nargs=-1, required=True,
                type=click.Path(exists=True))
@click.argument("calibration", type=click.Path(exists=True, dir_okay=False))
@output_dir_option
@crosscheck_cli.crosscheck_options
@click.pass_context
def command(ctx, rig, captures, calibration, output, t_mode, t_mm, radius, fuse):
    """scan -> triangulate -> crosscheck of line-sweep captures in one process: the same
    artifacts as the three commands (peaks.h5, points.h5, crosscheck.h5 and the
    crosscheck's PLYs and class map, each with its own provenance), without starting
    Python three times per capture. One capture writes into DIR; several (a dive) write
    into DIR/<capture folder name> each, and a capture with bad input is reported in one
    line and skipped while the others run (exit status 2 at the end). The rig's
    processing settings apply to every stage."""
    from ..errors import InputError
    from ..stages import process

    batch = len(captures) > 1

    def done(cap, out, s, error):
        if error is not None:
            click.echo(f"turbid3d: error: {error}", err=True)
            return
        if batch:
            click.echo(f"== {cap} -> {out}")
        scan_cli.echo_summary(s["scan"])
        triangulate_cli.echo_summary(s["triangulate"])
        crosscheck_cli.echo_summary(s["crosscheck"])
        sec = s["seconds"]
        click.echo("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in sec.items()))

    options = crosscheck_cli.options_of(t_mode, t_mm, radius, fuse)
    if not batch:  # one capture: its error is the command's, as for every command
        done(captures[0], output, process.run(rig, captures[0], calibration, output, options,
                                              reporter=reporter(ctx)), None)
        return
    failed = process.run_batch(rig, list(captures), calibration, output, options,
                               reporter=reporter(ctx), on_done=done)
    if failed:
        raise InputError(f"{len(failed)} of {len(captures)} captures failed (each reported "
                         f"above): " + ", ".join(str(c) for c, _ in failed))
