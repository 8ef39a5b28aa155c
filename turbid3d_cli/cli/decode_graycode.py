"""`turbid3d decode-graycode CAPTURE -o OUT`"""

import click

from .options import FiniteRange, output_dir_option, reporter


def _size(ctx, param, value):
    if value is None:
        return None
    try:
        w, h = (int(v) for v in value.lower().split("x"))
        if w < 2 or h < 2:
            raise ValueError
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 1024x768, got {value!r}")
    return (w, h)


@click.command("decode-graycode")
@click.argument("capture", type=click.Path(exists=True))
@output_dir_option
@click.option("--camera", "cameras", multiple=True,
              help="Decode only this camera (repeatable; default: every camera).")
@click.option("--projector", callback=_size, metavar="WxH",
              help="Projector size, for a plain folder of numbered images without "
                   "capture.yaml (e.g. 1024x768).")
@click.option("--column-bits", type=click.IntRange(0, 16),
              help="Plain folder: column bits (default ceil(log2 width), or from the "
                   "frame count).")
@click.option("--row-bits", type=click.IntRange(0, 16),
              help="Plain folder: row bits (default ceil(log2 height), or from the frame "
                   "count).")
@click.option("--bit-depth", type=click.IntRange(1, 16),
              help="Camera bit depth where capture.yaml does not give it, or of a plain "
                   "folder (default 8 for 8-bit images, else 16).")
@click.option("--shadow-dn", type=FiniteRange(min=0),
              help="A pixel is in shadow when white - black is at most this (DN) "
                   "[default: 4 at 8 bit, scaled to the bit depth; OpenCV uses 40].")
@click.option("--contrast-dn", type=FiniteRange(min=0),
              help="Smallest |pattern - inverse| of every bit (DN) [default: 3 at 8 bit, "
                   "scaled].")
@click.option("--contrast-rel", type=FiniteRange(0, 1),
              help="... and at least this fraction of the pixel's own white - black "
                   "[default: 0.15].")
@click.option("--no-consistency", is_flag=True,
              help="Do not require the lit frame above and the unlit frame below the "
                   "pixel's (white + black) / 2.")
@click.option("--strict-edges", is_flag=True,
              help="Invalidate pixels that straddle a stripe edge (OpenCV's rule) instead "
                   "of keeping them (their error is at most one projector pixel).")
@click.option("--robust", is_flag=True,
              help="Direct/global bit classification (Moreno & Taubin) for strong scatter.")
@click.option("--outlier-px", type=FiniteRange(min=0),
              help="Flag values more than this (projector px) from their 3x3 neighbours' "
                   "median [default: off].")
@click.option("--no-previews", is_flag=True, help="Do not write the PNG previews.")
@click.pass_context
def command(ctx, capture, output, cameras, projector, column_bits, row_bits, bit_depth,
            shadow_dn, contrast_dn, contrast_rel, no_consistency, strict_edges, robust, outlier_px,
            no_previews):
    """Decode a Gray code capture into per-camera projector column and row maps.

    CAPTURE is a capture folder (capture.yaml + stacks) or a plain folder of numbered
    PNG/TIFF images of one camera (then give --projector). Writes OUT/decoded.h5 and
    PNG previews in OUT/previews/.
    """
    from ..stages import decode_graycode

    overrides = {"shadow_dn": shadow_dn, "contrast_dn": contrast_dn,
                 "contrast_rel": contrast_rel, "outlier_px": outlier_px}
    if no_consistency:
        overrides["consistency"] = False
    if robust:
        overrides["robust"] = True
    if strict_edges:
        overrides["edge_tolerant"] = False
    summary = decode_graycode.run(capture, output, cameras=cameras or None,
                                  projector=projector, column_bits=column_bits,
                                  row_bits=row_bits, bit_depth=bit_depth,
                                  overrides=overrides, previews=not no_previews,
                                  reporter=reporter(ctx))
    for cam, s in summary.items():
        bad = ", ".join(f"{k} {v / max(1, sum(s['counts'].values())):.1%}"
                        for k, v in s["counts"].items() if k != "valid" and v)
        click.echo(f"{cam}: {s['valid_fraction']:.1%} of pixels decoded ({bad or 'none invalid'})")
    click.echo(f"-> {output}/decoded.h5")
