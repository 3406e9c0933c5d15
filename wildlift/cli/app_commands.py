"""The browser tool: ``annotate`` serves `wildlift.annotate.app.AnnotationApp`."""

from __future__ import annotations

import secrets
import socket
import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

from wildlift.cli.options import store_option

if TYPE_CHECKING:
    from wildlift.annotate.gate import TokenGate

PORT_TRIES = 32
"""How many ports up from --port the gate tries, as viser does when one is busy."""


def _wait() -> None:
    """Serve until Ctrl-C (KeyboardInterrupt)."""
    while True:
        time.sleep(3600)


def _shown(host: str) -> str:
    """The host as a URL names it: this machine's name for the any-address."""
    if host in ("0.0.0.0", "::"):
        return socket.gethostname()
    return f"[{host}]" if ":" in host else host


def _gate(host: str, port: int, upstream: int, token: str) -> TokenGate:
    """A started gate on ``host:port``, or on the next free port up from it."""
    from wildlift.annotate.gate import TokenGate
    from wildlift.errors import InputError

    first: InputError | None = None
    for attempt in range(port, port + PORT_TRIES) if port else [0]:
        gate = TokenGate(host, attempt, upstream, token)
        try:
            gate.start()
            return gate
        except InputError as error:
            first = first or error
    assert first is not None
    raise first


@click.command()
@store_option
@click.argument("video_id")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to serve on (0.0.0.0 lets other machines connect, with the token).")
@click.option("--port", type=int, default=8080, show_default=True,
              help="Port to serve on; a busy one moves up to the next free one.")
@click.option("--token", envvar="WILDLIFT_TOKEN",
              help="The token other machines must present (or $WILDLIFT_TOKEN); a loopback "
                   "host needs none  [default: a new random one, printed at start].")
def annotate(store_path: Path, video_id: str, host: str, port: int, token: str | None) -> None:
    """Serve the box tool for VIDEO_ID in the browser: the frame's point cloud, every box
    with its provenance, a gizmo on the selected box, keyframes, face labels, snapping,
    review, merge and split, undo and notes. Every action is an event in the store;
    several people may work at once (a conflicting edit is refused with a notice).
    Stop it with Ctrl-C.

    On a host other than loopback (127.0.0.1, ::1, localhost) the tool is served behind a
    token: open the printed URL, which carries it, and the browser keeps it in a cookie.

    Example:

    \b
        wildlift annotate --store ./survey DJI_0068
        wildlift annotate --store ./survey DJI_0068 --host 0.0.0.0 --port 8090
    """
    import viser

    from wildlift.annotate.app import AnnotationApp, check_video
    from wildlift.annotate.gate import check_token, is_loopback
    from wildlift.session import Session

    gated = not is_loopback(host)
    if gated:
        token = check_token(token or secrets.token_urlsafe(24))
    with Session.hold(store_path) as session:
        check_video(session, video_id)
        # Behind the gate viser listens on loopback only, on any free port.
        server = viser.ViserServer(host="127.0.0.1" if gated else host,
                                   port=0 if gated else port, verbose=False)
        app = gate = None
        try:
            if gated:
                assert token is not None
                gate = _gate(host, port, server.get_port(), token)
                url = f"http://{_shown(host)}:{gate.port}/?token={token}"
            else:
                url = f"http://{_shown(host)}:{server.get_port()}"
            app = AnnotationApp(session, video_id, server)
            click.echo(f"{video_id}: annotating at {url} (Ctrl-C stops)")
            _wait()
        except KeyboardInterrupt:
            click.echo("stopped")
        finally:
            if gate is not None:
                gate.stop()
            if app is not None:
                app.close()
            server.stop()
