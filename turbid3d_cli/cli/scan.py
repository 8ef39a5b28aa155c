"""`turbid3d scan RIG CAPTURE -o PEAKS.h5 [--calibration CAL.yaml]`"""

import click

from .options import reporter, rig_argument


def _threshold(ctx, param, value):
    if value is None or value == "auto":
        return value
    try:
        v = float(value)
    except ValueError:
        raise click.BadParameter(f"expected 'auto' or a number of DN, got {value!r}") from None
    if not 0 < v < float("inf"):
        raise click.BadParameter("must be a positive number of DN")
    return v


@click.command("scan")
@rig_argument
@click.argument("capture", type=click.Path(exists=True))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Peaks artifact to write (HDF5).")
@click.option("--peaks", type=click.IntRange(1, 4), default=None,
              help="K strongest peaks per pixel (default: the rig's processing.scan.peaks).")
@click.option("--threshold", callback=_threshold, default=None,
              help="'auto' (threshold_sigma x measured noise) or DN after filtering "
                   "(default: the rig's).")
@click.option("--interpolator", type=click.Choice(["gaussian", "parabolic", "centroid"]),
              default=None, help="Sub-frame refinement (default: the rig's).")
@click.option("-c", "--calibration", type=click.Path(exists=True, dir_okay=False),
              default=None,
              help="Keep only peaks whose projector column can triangulate inside the "
                   "rig's depth gate, filtering only around them (~1.5x faster on the paper "
                   "rig; the K slots go to peaks that can become points).")
@click.pass_context
def command(ctx, rig, capture, output, peaks, threshold, interpolator, calibration):
    """Find the K strongest peaks per pixel of a line-sweep capture, after the
    spatiotemporal high-pass filter, streaming the stacks (memory independent of the
    number of frames)."""
    from ..stages import scan

    opts = scan.ScanOptions(peaks=peaks, threshold=threshold, interpolator=interpolator)
    summary = scan.run(rig, capture, output, opts, reporter=reporter(ctx),
                       calibration=calibration)
    echo_summary(summary)
    click.echo(f"peaks -> {output}")


def echo_summary(summary):
    from ..stages import scan

    for cam, s in summary.items():
        click.echo(f"{cam}: {s['peaks_found']} peaks in {s['pixels_with_peaks']} pixels "
                   f"(noise {s['noise_dn']:.2f} DN, threshold {s['threshold_dn']:.1f} DN, "
                   f"{s['frames_per_second']:.0f} frames/s{scan.compiling(s)}{_gated(s)}"
                   f"{_clipped(s)})")


def _clipped(s):
    n = s.get("saturated_peaks")
    return f", {n} clipped" if n else ""


def _gated(s):
    f = s.get("filtered_fraction", 1.0)
    return f", depth gate: {100 * f:.0f} % of the sweep filtered" if f < 1.0 else ""
