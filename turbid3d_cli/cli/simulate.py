"""`turbid3d simulate RIG SCENE -o OUT`"""

import click

from .options import FiniteRange, jobs_option, output_dir_option, reporter


def _ntu_list(ctx, param, value):
    if value is None:
        return None
    try:
        vals = tuple(float(v) for v in value.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {value!r}") from None
    if not vals or any(not 0 <= v <= 50 for v in vals):  # NaN too
        raise click.BadParameter("expected NTU values between 0 and 50")
    return tuple(dict.fromkeys(vals))  # 0.3,0.30 is one capture


@click.command("simulate")
@click.argument("rig", type=click.Path(exists=True, dir_okay=False))
@click.argument("scene", type=click.Path(exists=True, dir_okay=False))
@output_dir_option
@click.option("--ntu", callback=_ntu_list, default=None,
              help="Scan turbidities, e.g. 0,0.3,1.4,3.3,6,8 (default: the scene's list).")
@click.option("--poses", type=click.IntRange(0, 200), default=None,
              help="Calibration board poses every device sees whole (default: the "
                   "scene's; 0: no calibration captures).")
@click.option("--corner-poses", type=click.IntRange(0, 200), default=None,
              help="... and poses one camera sees whole, towards its image corners "
                   "(default: the scene's).")
@click.option("--calib-ntu", type=FiniteRange(0, 50), default=None,
              help="Turbidity of the calibration captures (default: the scene's, clear).")
@click.option("--no-scans", is_flag=True, help="Only the calibration captures.")
@click.option("--components", is_flag=True,
              help="Also write the noise-free direct, forward-scatter and backscatter "
                   "components (electrons) per capture and camera.")
@click.option("--seed", type=int, default=None, help="Override the scene's seed.")
@click.option("--stack-format", type=click.Choice(["tiff", "png"]), default="tiff",
              show_default=True,
              help="Camera stacks as multi-page TIFF, or folders of numbered PNGs.")
@jobs_option
@click.pass_context
def command(ctx, rig, scene, output, ntu, poses, corner_poses, calib_ntu, no_scans, components,
            seed, stack_format, jobs):
    """Render the rig in turbid water: calibration captures (Gray code on a board), line-sweep
    scans of the scene at each NTU, the true calibration and per-pixel ground truth."""
    from ..stages import simulate

    opts = simulate.SimulateOptions(ntu=ntu, poses=poses, corner_poses=corner_poses,
                                    calib_ntu=calib_ntu, scans=not no_scans,
                                    components=components, seed=seed, jobs=jobs,
                                    stack_format=stack_format)
    made = simulate.run(rig, scene, output, opts, reporter=reporter(ctx))
    click.echo(f"calibration_true.yaml -> {output}/calibration_true.yaml")
    for key in ("calibration", "scans"):
        for folder in made[key]:
            click.echo(f"{key[:-1] if key == 'scans' else key}: {output}/{folder}")
