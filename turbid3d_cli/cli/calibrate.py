"""`turbid3d calibrate POSE... -o OUT`"""

import click

from .options import FiniteRange, output_dir_option, reporter


def _pair(kind):
    def parse(ctx, param, value):
        if value is None:
            return None
        try:
            a, b = (kind(v) for v in value.lower().split("x"))
        except ValueError:
            raise click.BadParameter(f"expected AxB such as 9x6, got {value!r}")
        return (a, b)
    return parse


@click.command("calibrate")
@click.argument("poses", nargs=-1, required=True, type=click.Path(exists=True))
@output_dir_option
@click.option("--rig", type=click.Path(exists=True, dir_okay=False),
              help="Rig YAML whose `board` section describes the board.")
@click.option("--board", "kind", type=click.Choice(["marked_checkerboard", "checkerboard"]),
              help="Board kind (default: the rig's, else checkerboard).")
@click.option("--inner-corners", callback=_pair(int), metavar="COLSxROWS",
              help="Inner corners of the board, e.g. 9x6.")
@click.option("--square-mm", type=FiniteRange(min=0, min_open=True),
              help="Square size (mm).")
@click.option("--marker-square", callback=_pair(int), metavar="AxB",
              help="Marked board: (a, b) of the partly filled square.")
@click.option("--marker-fill", type=FiniteRange(0.1, 0.9),
              help="Marked board: filled fraction of the marker square.")
@click.option("--projector", callback=_pair(int), metavar="WxH",
              help="Projector size for plain image folders without capture.yaml.")
@click.option("--camera", "cameras", multiple=True,
              help="Use only this camera (repeatable; default: every camera in the captures).")
@click.option("--no-projector", is_flag=True,
              help="Calibrate the cameras only (ignore any Gray code in the captures).")
@click.option("--model", "models", multiple=True,
              type=click.Choice(["none", "k1", "k1k2", "k1k2k3", "k1k2p1p2", "k1k2p1p2k3"]),
              help="Distortion model candidates (repeatable; default: all, chosen by "
                   "leave-one-pose-out error). Give one to force it.")
@click.option("--patch-px", type=click.IntRange(3, 100),
              help="Half-size of the decoded patch around a corner for its projector "
                   "coordinates [default: half a square, 5..25].")
@click.option("--outlier-factor", type=FiniteRange(min=1), default=3.0,
              show_default=True,
              help="A pose is dropped for a device when its RMS exceeds this x the median ...")
@click.option("--outlier-floor-px", type=FiniteRange(min=0), default=0.5,
              show_default=True, help="... and this many px.")
@click.option("--no-loo", is_flag=True,
              help="Skip the leave-one-pose-out validation (and with it the jackknife of "
                   "the focal lengths: the verdict judges the fit's alone).")
@click.option("--shadow-dn", type=FiniteRange(min=0),
              help="Decoding: shadow threshold (DN), as decode-graycode.")
@click.option("--contrast-dn", type=FiniteRange(min=0),
              help="Decoding: smallest |pattern - inverse| (DN), as decode-graycode.")
@click.option("--contrast-rel", type=FiniteRange(0, 1),
              help="Decoding: ... and this fraction of the pixel's own white - black, as "
                   "decode-graycode (lower it for turbid poses).")
@click.option("--robust", is_flag=True, help="Decoding: direct/global bit classification.")
@click.pass_context
def command(ctx, poses, output, rig, kind, inner_corners, square_mm, marker_square,
            marker_fill, projector, cameras, no_projector, models, patch_px, outlier_factor,
            outlier_floor_px, no_loo, shadow_dn, contrast_dn, contrast_rel, robust):
    """Calibrate cameras and projector from board poses lit by Gray code.

    POSES are capture folders, a folder of pose_*/ captures (as `simulate` writes),
    plain folders of numbered images (with --projector), or decoded.h5 files. Writes
    OUT/calibration.yaml, OUT/summary.txt (also printed), OUT/report.png and
    OUT/corners.yaml.
    """
    from ..stages import calibrate

    board = calibrate.board_from_options(rig, kind=kind, inner=inner_corners,
                                         square_mm=square_mm, marker_square=marker_square,
                                         marker_fill=marker_fill)
    decode = {"shadow_dn": shadow_dn, "contrast_dn": contrast_dn, "contrast_rel": contrast_rel}
    if robust:
        decode["robust"] = True
    opts = calibrate.CalibrateOptions(
        projector=projector, cameras=tuple(cameras) or None,
        use_projector=not no_projector, decode=decode,
        models=tuple(models) if models else calibrate.CalibrateOptions().models,
        patch_half_px=patch_px, outlier_factor=outlier_factor,
        outlier_floor_px=outlier_floor_px, leave_one_out=not no_loo,
        **calibrate.rig_options(rig))
    result = calibrate.run(poses, output, board=board, options=opts, reporter=reporter(ctx))
    click.echo(result["summary"], nl=False)
    click.echo(f"-> {output}/calibration.yaml, summary.txt, report.png")
