"""`turbid3d process RIG CAPTURE... CALIBRATION -o DIR`: scan, triangulate, crosscheck."""

import traceback
from pathlib import Path

import click

from . import crosscheck as crosscheck_cli
from . import scan as scan_cli
from . import triangulate as triangulate_cli
from .options import echo_error, output_dir_option, reporter, rig_argument


@click.command("process")
@rig_argument
@click.argument("captures", metavar="CAPTURE...", nargs=-1, type=click.Path(exists=True))
@click.argument("calibration", type=click.Path(exists=True))
@output_dir_option
@click.option("--each", is_flag=True,
              help="Write every capture into DIR/<capture folder name>, also when there "
                   "is only one (a shell glob may match one).")
@click.option("--resume", is_flag=True,
              help="Skip a capture whose outputs are complete and were made by this "
                   "version from the same rig, capture and calibration files (by "
                   "checksum) with the same settings: an interrupted or extended batch "
                   "reruns only what is missing or changed.")
@crosscheck_cli.crosscheck_options
@click.pass_context
def command(ctx, rig, captures, calibration, output, each, resume, t_mode, t_mm, radius,
            fuse, surface_check):
    """scan -> triangulate -> crosscheck of line-sweep captures in one process: the same
    artifacts as the three commands (peaks.h5, points.h5, crosscheck.h5 and the
    crosscheck's PLYs and class map, each with its own provenance), without starting
    Python three times per capture. One capture writes into DIR; several (a dive), or
    --each, write into DIR/<capture folder name> each, and a capture with bad input is
    reported in one line and skipped while the others run (exit status 2 at the end);
    DIR/process_summary.csv then lists every capture's status and counts. A capture that
    fails leaves none of its artifacts, old or new; a run stopped by Ctrl-C, SIGTERM or
    a full disk puts an earlier run's back as they were. The rig's processing settings apply
    to every stage. With --resume, captures already done are skipped (listed as
    'up to date')."""
    from ..errors import InputError
    from ..stages import process

    if not captures or Path(calibration).is_dir():  # RIG CAPTURE -o DIR: click took the
        what = (f"{calibration} is a folder (a capture?), and no CALIBRATION file follows"
                if Path(calibration).is_dir() else "no CAPTURE folder given")
        raise click.UsageError(f"{what}: give RIG CAPTURE... CALIBRATION", ctx)
    options = crosscheck_cli.options_of(t_mode, t_mm, radius, fuse, surface_check)
    if len(captures) == 1 and not each:  # its error is the command's, as for every command
        if resume and process.up_to_date(rig, captures[0], calibration, output, options):
            click.echo(f"{captures[0]} -> {output}: up to date")
            return
        _echo(process.run(rig, captures[0], calibration, output, options,
                          reporter=reporter(ctx)))
        return
    verbose = bool((ctx.find_root().obj or {}).get("verbose"))

    def done(cap, out, s, error):
        if error is None and s.get("up_to_date"):
            click.echo(f"== {cap} -> {out}: up to date")
            return
        if error is None:
            click.echo(f"== {cap} -> {out}")
            _echo(s)
            return
        if verbose:
            traceback.print_exception(error)
        msg = str(error)
        echo_error(msg if Path(cap).name in msg else f"{cap}: {msg}")

    failed = process.run_batch(rig, list(captures), calibration, output, options,
                               reporter=reporter(ctx), on_done=done, each=True,
                               resume=resume)
    if failed:
        raise InputError(f"{len(failed)} of {len(captures)} captures failed (each reported "
                         f"above): " + ", ".join(str(c) for c, _ in failed))
    click.echo(f"{len(captures)} of {len(captures)} captures -> {output}")


def _echo(s):
    scan_cli.echo_summary(s["scan"])
    triangulate_cli.echo_summary(s["triangulate"])
    crosscheck_cli.echo_summary(s["crosscheck"])
    click.echo("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in s["seconds"].items()))
