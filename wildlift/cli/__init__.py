"""The ``wildlift`` command: a thin click layer, one service call per command.

Errors of the WildLIFT and store families become one line on stderr and exit 1.
"""

from __future__ import annotations

from importlib.metadata import entry_points

import click

from wildlift import __version__
from wildlift.errors import USER_ERRORS

CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


class WildliftGroup(click.Group):
    """A group that maps WildLIFT and store errors to one clear line."""

    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except USER_ERRORS as error:
            raise click.ClickException(str(error)) from None


@click.group(cls=WildliftGroup, context_settings=CONTEXT_SETTINGS)
@click.version_option(__version__, prog_name="wildlift")
def main() -> None:
    """WildLIFT: lift drone wildlife video to 3D tracks, boxes and viewpoint coverage.

    Every pipeline output and every human edit is an event in a store (a folder);
    views, exports and queries are built from it.

    Example:

    \b
        wildlift store init --store ./survey && wildlift query --store ./survey "SELECT 1"
    """


def _register() -> None:
    from wildlift.cli import (
        annotate_commands,
        app_commands,
        rt_commands,
        run_commands,
        sim_commands,
        store_commands,
        telemetry_commands,
        viewpoint_commands,
    )

    main.add_command(store_commands.store)
    main.add_command(store_commands.query)
    main.add_command(sim_commands.sim)
    main.add_command(telemetry_commands.telemetry)
    for command in (rt_commands.ingest, rt_commands.reconstruct, rt_commands.segment,
                    rt_commands.track, annotate_commands.fit, annotate_commands.edit,
                    annotate_commands.history, viewpoint_commands.viewpoints,
                    app_commands.annotate, run_commands.run):
        main.add_command(command)
    # Commands of other packages (the exporters) plug in by entry point: wildlift itself
    # never imports them.
    for entry in entry_points(group="wildlift.commands"):
        main.add_command(entry.load(), entry.name)


_register()
