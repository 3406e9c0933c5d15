"""The ``wildlift`` command: a thin click layer, one service call per command.

Errors of the WildLIFT and store families become one line on stderr and exit 1.
"""

from __future__ import annotations

from importlib.metadata import entry_points

import click

from wildlift import __version__
from wildlift.errors import USER_ERRORS

CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


_plugins_loaded = False


def load_plugins() -> None:
    """Add the commands other packages (the exporters) declare under the
    ``wildlift.commands`` entry point; wildlift itself never imports them. Loaded on first
    use, not at import: a plug-in module imports `wildlift.cli`, so loading it here at import
    time would be circular."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for entry in entry_points(group="wildlift.commands"):
        main.add_command(entry.load(), entry.name)


class WildliftGroup(click.Group):
    """A group that maps WildLIFT and store errors to one clear line and lists the
    plug-in commands with its own."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        load_plugins()
        return super().list_commands(ctx)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        load_plugins()
        return super().get_command(ctx, name)

    def add_command(self, cmd: click.Command, name: str | None = None) -> None:
        _settle(cmd)
        super().add_command(cmd, name)

    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except USER_ERRORS as error:
            raise click.ClickException(str(error)) from None


def _settle(command: click.Command) -> None:
    """Give a command (and a group's own) the CLI's help options and width, so that its
    help reads the same run under ``wildlift`` or on its own: click builds a command's help
    option once, from the first context that asks."""
    command.context_settings = {**CONTEXT_SETTINGS, **command.context_settings}
    if isinstance(command, click.Group):
        for sub in command.commands.values():
            _settle(sub)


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
        batch_commands,
        eval_commands,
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
                    rt_commands.track, annotate_commands.fit, annotate_commands.stitch,
                    annotate_commands.edit,
                    annotate_commands.history, viewpoint_commands.viewpoints,
                    app_commands.annotate, run_commands.run,
                    batch_commands.batch, eval_commands.eval_command,
                    eval_commands.eval_suite):
        main.add_command(command)


_register()
