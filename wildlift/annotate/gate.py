"""A token gate in front of the annotation server, for hosts other than loopback.

viser serves its page and its websocket on one port and has no way to authenticate, so
on a shared network anyone who can reach the port could edit the store. The gate listens
in its place and forwards only connections that present the token: in the query string
(the URL the CLI prints) or in the cookie the gate sets on that first answer, which the
page's later requests (static assets, the websocket) then carry. viser itself stays on
127.0.0.1. The token is never logged nor echoed.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import re
import threading
from urllib.parse import parse_qs, urlsplit

from wildlift.errors import InputError

HEAD_LIMIT = 64 * 1024
"""The most bytes a request head may take; a larger one is answered 431."""

HEAD_TIMEOUT_S = 30.0
"""How long a client may take to send its request head before it is dropped."""

COOKIE = "wildlift_token"
_TOKEN_CHARS = re.compile(r"[A-Za-z0-9._~-]+")  # safe unquoted in a URL and a cookie
_CHUNK = 64 * 1024


def is_loopback(host: str) -> bool:
    """Whether ``host`` is only reachable from this machine (127.0.0.0/8, ::1, localhost),
    where the annotation server needs no gate."""
    name = host.strip().strip("[]").lower()
    if name == "localhost":
        return True
    try:
        address = ipaddress.ip_address(name)
    except ValueError:
        return False
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address.is_loopback


def check_token(token: str) -> str:
    """``token`` if it can stand unquoted in the printed URL and in the cookie."""
    if not _TOKEN_CHARS.fullmatch(token):
        raise InputError("the token must be letters, digits, '.', '_', '~' or '-'")
    return token


async def _refuse(writer: asyncio.StreamWriter, status: str, body: str) -> None:
    """Answer with a short plain-text ``status``; the caller then closes."""
    data = body.encode()
    writer.write((f"HTTP/1.1 {status}\r\nContent-Type: text/plain; charset=utf-8\r\n"
                  f"Content-Length: {len(data)}\r\nConnection: close\r\n\r\n").encode()
                 + data)
    await writer.drain()


class TokenGate:
    """Listens on ``host:port`` and forwards authorised connections, byte for byte, to
    ``127.0.0.1:upstream_port``; runs its own event loop in a daemon thread."""

    def __init__(self, host: str, port: int, upstream_port: int, token: str) -> None:
        check_token(token)
        self._host, self._wanted, self._upstream = host, port, upstream_port
        self._token = token.encode()
        self._cookie = (f"Set-Cookie: {COOKIE}={token}; HttpOnly; SameSite=Strict; "
                        "Path=/\r\n").encode()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.Server | None = None
        self._bound: int | None = None
        self._thread: threading.Thread | None = None
        self._tasks: set[asyncio.Task[object]] = set()
        self._ends: set[asyncio.StreamWriter] = set()  # both sides of every open connection

    @property
    def port(self) -> int:
        """The port bound (the one asked for, or the free one chosen for port 0)."""
        if self._bound is None:
            raise InputError("the token gate is not started")
        return self._bound

    def start(self) -> None:
        """Bind now, so a busy or unknown address fails here, then serve in the background."""
        loop = asyncio.new_event_loop()
        try:
            self._server = loop.run_until_complete(asyncio.start_server(
                self._serve, self._host, self._wanted, limit=HEAD_LIMIT))
        except OSError as error:
            loop.close()
            reason = error.strerror or str(error)
            raise InputError(f"cannot serve on {self._host}:{self._wanted}: {reason}") from None
        self._bound = self._server.sockets[0].getsockname()[1]
        self._loop = loop
        self._thread = threading.Thread(target=loop.run_forever, name="wildlift-gate",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop listening and drop every open connection."""
        loop, self._loop = self._loop, None
        if loop is None or self._thread is None:
            return
        asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(timeout=10)
        loop.call_soon_threadsafe(loop.stop)
        self._thread.join(timeout=10)
        loop.close()

    async def _shutdown(self) -> None:
        assert self._server is not None
        self._server.close()
        # Closing the sockets ends every pipe; cancelling the tasks instead trips a bug of
        # Python 3.11's streams that logs a traceback per connection.
        for end in list(self._ends):
            end.close()
        if self._tasks:
            await asyncio.wait(self._tasks, timeout=5)
        await self._server.wait_closed()

    def _authorised(self, head: bytes) -> tuple[bool, bool]:
        """(authorised, by the query string) for a request head."""
        lines = head.decode("latin-1").split("\r\n")
        target = lines[0].split(" ")[1] if lines[0].count(" ") >= 2 else ""
        query = parse_qs(urlsplit(target).query)
        if any(self._matches(value) for value in query.get("token", [])):
            return True, True
        for line in lines[1:]:
            name, _, value = line.partition(":")
            if name.strip().lower() != "cookie":
                continue
            for pair in value.split(";"):
                key, _, candidate = pair.strip().partition("=")
                if key == COOKIE and self._matches(candidate):
                    return True, False
        return False, False

    def _matches(self, candidate: str) -> bool:
        return hmac.compare_digest(candidate.encode(), self._token)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        self._ends.add(writer)
        upstream: asyncio.StreamWriter | None = None
        try:
            try:
                head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HEAD_TIMEOUT_S)
            except asyncio.LimitOverrunError:
                await _refuse(writer, "431 Request Header Fields Too Large",
                              "request head too large\n")
                return
            except (asyncio.IncompleteReadError, TimeoutError):
                return
            allowed, by_query = self._authorised(head)
            if not allowed:
                await _refuse(writer, "403 Forbidden", "a token is needed: open the URL "
                              "that 'wildlift annotate' printed\n")
                return
            try:
                up_reader, upstream = await asyncio.open_connection("127.0.0.1", self._upstream)
                self._ends.add(upstream)
            except OSError:
                await _refuse(writer, "502 Bad Gateway", "the annotation server is down\n")
                return
            upstream.write(head)
            outward = asyncio.ensure_future(_pipe(reader, upstream))
            try:
                if by_query:
                    await self._forward_head(up_reader, writer)
                await _pipe(up_reader, writer)
            finally:
                outward.cancel()
        except (ConnectionError, OSError):
            pass  # either side went away: nothing to tell anyone
        finally:
            for end in (writer, upstream):
                if end is not None:
                    end.close()
                    self._ends.discard(end)
            self._tasks.discard(task)

    async def _forward_head(self, src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
        """Forward the upstream's first response head with the cookie added, so the page's
        later requests pass without the token in their URL."""
        try:
            head = await src.readuntil(b"\r\n\r\n")
        except asyncio.IncompleteReadError as short:
            dst.write(short.partial)
            return
        except asyncio.LimitOverrunError:
            return  # a head this large is not viser's; pass it on untouched
        dst.write(head[:-2] + self._cookie + b"\r\n")
        await dst.drain()


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    """Copy until ``src`` ends, then half-close ``dst`` so the far side sees the end too."""
    try:
        while data := await src.read(_CHUNK):
            dst.write(data)
            await dst.drain()
        if dst.can_write_eof():
            dst.write_eof()
    except (ConnectionError, OSError):
        dst.close()
