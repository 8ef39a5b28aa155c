"""`turbid3d triangulate RIG PEAKS CALIBRATION -o POINTS.h5 [--ply POINTS.ply]`"""

import click

from .options import reporter, rig_argument


@click.command("triangulate")
@rig_argument
@click.argument("peaks", type=click.Path(exists=True, dir_okay=False))
@click.argument("calibration", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Points artifact to write (HDF5).")
@click.option("--ply", type=click.Path(dir_okay=False), default=None,
              help="Also write every valid candidate of both cameras as PLY.")
@click.pass_context
def command(ctx, rig, peaks, calibration, output, ply):
    """Intersect each candidate peak's projector column with its pixel's ray (lens
    distortion of camera and projector handled exactly), gated by the rig's depth range;
    points in camera 1's frame."""
    from ..stages import triangulate

    summary = triangulate.run(rig, peaks, calibration, output, ply=ply, reporter=reporter(ctx))
    echo_summary(summary)
    click.echo(f"points -> {output}" + (f", {ply}" if ply else ""))


def echo_summary(summary):
    for cam, s in summary.items():
        seconds = s["rays_seconds"] + s["solve_seconds"] + s["indirect_seconds"]
        click.echo(f"{cam}: {s['valid']} valid candidates, {s['indirect']} explained as "
                   f"indirect light ({seconds:.2f} s)")
