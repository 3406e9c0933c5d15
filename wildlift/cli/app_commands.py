"""The browser tool: ``annotate`` serves `wildlift.annotate.app.AnnotationApp`."""

from __future__ import annotations

import time
from pathlib import Path

import click

from wildlift.cli.store_commands import store_option


def _wait() -> None:
    """Serve until Ctrl-C (KeyboardInterrupt)."""
    while True:
        time.sleep(3600)


@click.command()
@store_option
@click.argument("video_id")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to serve on (0.0.0.0 lets other machines connect).")
@click.option("--port", type=int, default=8080, show_default=True,
              help="Port to serve on; a busy one moves up to the next free one.")
def annotate(store_path: Path, video_id: str, host: str, port: int) -> None:
    """Serve the box tool for VIDEO_ID in the browser: the frame's point cloud, every box
    with its provenance, a gizmo on the selected box, keyframes, face labels, snapping,
    review, merge and split, undo and notes. Every action is an event in the store;
    several people may work at once (a conflicting edit is refused with a notice).
    Stop it with Ctrl-C.

    Example:

    \b
        wildlift annotate --store ./survey DJI_0068
        wildlift annotate --store ./survey DJI_0068 --host 0.0.0.0 --port 8090
    """
    import viser

    from wildlift.annotate.app import AnnotationApp
    from wildlift.service import holding

    with holding(store_path):
        server = viser.ViserServer(host=host, port=port, verbose=False)
        app = None
        try:
            app = AnnotationApp(store_path, video_id, server)
            shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
            click.echo(f"{video_id}: annotating at http://{shown}:{server.get_port()} "
                       "(Ctrl-C stops)")
            _wait()
        except KeyboardInterrupt:
            click.echo("stopped")
        finally:
            if app is not None:
                app.close()
            server.stop()
