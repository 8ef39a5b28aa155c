"""Options shared by several commands, declared once."""

from __future__ import annotations

from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:  # the stages (and the YAML config they import) load with a command
    from ..stages.common import Reporter


class FiniteRange(click.FloatRange):
    """click's FloatRange, which lets NaN through (every comparison with it is false)."""

    def convert(self, value, param, ctx):
        v = super().convert(value, param, ctx)
        if v != v:
            self.fail("nan is not a number", param, ctx)
        return v


def echo_error(message):
    """The one line every expected failure gets on stderr."""
    click.echo(f"turbid3d: error: {message}", err=True)


def reporter(ctx) -> Reporter:
    from ..stages.common import Reporter

    obj = ctx.find_root().obj or {}
    return Reporter(quiet=obj.get("quiet", False), verbose=obj.get("verbose", False))


rig_argument = click.argument("rig", type=click.Path(exists=True, dir_okay=False))
output_dir_option = click.option("-o", "--output", "output", required=True,
                                 type=click.Path(file_okay=False),
                                 help="Output folder (created if missing).")
jobs_option = click.option("-j", "--jobs", type=click.IntRange(1, 64), default=None,
                           help="Worker processes (default: all cores).")


def not_built(name, issue):
    """A registered command whose stage a later issue builds."""

    @click.command(name, context_settings={"ignore_unknown_options": True},
                   help=f"(not built yet: see issue {issue})")
    @click.argument("args", nargs=-1, type=click.UNPROCESSED)
    def command(args):
        raise click.ClickException(f"'{name}' is not built yet (issue {issue})")

    return command
