"""`turbid3d crosscheck RIG POINTS CALIBRATION -o CROSSCHECK.h5`"""

import click

from .options import FiniteRange, reporter, rig_argument


def crosscheck_options(f):
    """--t-mode, --t-mm, --radius, --fuse, --surface-check (shared with `process`)."""
    for option in reversed([
        click.option("--t-mode", type=click.Choice(["fixed", "scaled", "depth"]),
                     default=None,
                     help="Close/Far threshold: fixed t_mm; scaled: t of each pair's depth "
                          "from the calibration (the column floor of both cameras and a "
                          "pixel's footprint; a --t-mm holds at the working distance); or "
                          "depth: t(Z) per candidate pair from its predicted depth "
                          "uncertainty (default: the rig's)."),
        click.option("--t-mm", type=FiniteRange(0, 1000, min_open=True), default=None,
                     help="Threshold t (mm; with t-mode scaled, at the working distance; "
                          "not with t-mode depth, which takes none; default: the rig's "
                          "t_mm, which 'auto' derives from the calibration)."),
        click.option("--radius", type=click.IntRange(0, 3), default=None,
                     help="Search radius in camera 2 (px; default: the rig's "
                          "neighbourhood_px); with --fuse also the window a partner is "
                          "averaged from where the projected pixel has none."),
        click.option("--fuse", is_flag=True,
                     help="Also store each verified point fused with its match in the "
                          "other camera, weighted by their predicted depth variances "
                          "(fused_point, fused_sigma_mm; the trusted PLY then holds "
                          "the fused points and their sigma_mm)."),
        click.option("--surface-check/--no-surface-check", default=None,
                     help="Demote a Trusted1 point that lies a projector column or more off "
                          "the robust local surface of its camera's Trusted1 neighbours "
                          "(or whose match does, in the other camera) to Untrusted3 "
                          "(default: the rig's surface_check, on; off: the paper's table "
                          "alone)."),
    ]):
        f = option(f)
    return f


def options_of(t_mode, t_mm, radius, fuse, surface_check):
    from ..stages import crosscheck

    return crosscheck.CrosscheckOptions(t_mode=t_mode, t_mm=t_mm, radius_px=radius, fuse=fuse,
                                        surface_check=surface_check)


@click.command("crosscheck")
@rig_argument
@click.argument("points", type=click.Path(exists=True, dir_okay=False))
@click.argument("calibration", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Cross-check artifact (HDF5); the PLYs and the class-map PNG are written "
                   "beside it (<stem>_trusted.ply, <stem>_classes.ply, <stem>_classes.png).")
@crosscheck_options
@click.pass_context
def command(ctx, rig, points, calibration, output, t_mode, t_mm, radius, fuse,
            surface_check):
    """Verify every candidate point of each camera in the other camera and give every
    pixel a trust class (Trusted1, Trusted0, Untrusted1/2/3)."""
    from ..stages import crosscheck

    s = crosscheck.run(rig, points, calibration, output, options_of(t_mode, t_mm, radius, fuse,
                                                                  surface_check),
                       reporter=reporter(ctx))
    echo_summary(s)


def echo_summary(s):
    if s["t_mode"] in ("fixed", "scaled"):
        click.echo(f"t = {s['t_mm']:.2f} mm ({s['t_rule']})")
    else:
        click.echo("t = t(Z) per candidate pair (t_mode depth)")
    for cam, counts in s["counts"].items():
        click.echo(f"{cam}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    if s.get("off_surface"):  # (None: the surface check was off)
        click.echo("off their surface (Trusted1 -> Untrusted3): " + ", ".join(
            f"{cam} {n}" for cam, n in s["off_surface"].items()))
    for key, c in s["agreement"].items():
        tot = sum(c.values())
        agree = c.get("Trusted1", 0)
        click.echo(f"{key.replace('_', ' ')}: Trusted1 {agree}/{tot}"
                   + (f" ({100 * agree / tot:.1f} %)" if tot else ""))
    click.echo("crosscheck -> " + ", ".join(s["files"]))
