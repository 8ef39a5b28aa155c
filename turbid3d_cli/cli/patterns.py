"""`turbid3d patterns RIG -o OUT`"""

import click

from .options import output_dir_option, reporter, rig_argument


@click.command("patterns")
@rig_argument
@output_dir_option
@click.option("--sequence", "which", type=click.Choice(["graycode", "line_sweep", "all"]),
              default="all", show_default=True, help="Which sequence to write.")
@click.option("--bits", type=click.Choice(["8", "16"]), default="8", show_default=True,
              help="PNG bit depth.")
@click.pass_context
def command(ctx, rig, output, which, bits):
    """Write the projector images (PNG at the projector's resolution) and the
    machine-readable sequence description for the Gray code and the line sweep."""
    from ..stages import patterns

    which = ("graycode", "line_sweep") if which == "all" else (which,)
    made = patterns.run(rig, output, which=which, bits=int(bits), reporter=reporter(ctx))
    for name, n in made.items():
        click.echo(f"{name}: {n} frames -> {output}/{name}/")
