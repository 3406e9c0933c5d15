"""The token gate: what reaches the annotation server from a non-loopback host."""

from __future__ import annotations

import http.client
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
import viser
from support.reliability import record
from support.sim import fitted_store
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from wildlift.annotate.gate import HEAD_LIMIT, TokenGate, is_loopback
from wildlift.errors import InputError
from wildlift.sim import simulate

TOKEN = "s3cret-token_value"


class _Hello(BaseHTTPRequestHandler):
    def do_GET(self) -> None:
        body = b"hello"
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        pass


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def upstream() -> Iterator[int]:
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Hello)
    thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    yield server.server_address[1]
    server.shutdown()
    server.server_close()


@pytest.fixture
def gate(upstream: int) -> Iterator[TokenGate]:
    g = TokenGate("127.0.0.1", 0, upstream, TOKEN)
    g.start()
    yield g
    g.stop()


def _get(port: int, path: str = "/", headers: dict[str, str] | None = None,
         ) -> tuple[int, bytes, http.client.HTTPMessage]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path, headers=headers or {})
        response = conn.getresponse()
        return response.status, response.read(), response.headers
    finally:
        conn.close()


def test_no_token_or_a_wrong_one_is_forbidden(gate):
    status, body, _ = _get(gate.port)
    assert status == 403 and b"token" in body and TOKEN.encode() not in body
    assert _get(gate.port, "/?token=wrong")[0] == 403
    assert _get(gate.port, "/", {"Cookie": "wildlift_token=wrong"})[0] == 403
    assert _get(gate.port, f"/?other={TOKEN}")[0] == 403


def test_query_token_passes_and_sets_the_cookie(gate):
    status, body, headers = _get(gate.port, f"/index.html?a=1&token={TOKEN}")
    assert (status, body) == (200, b"hello")
    cookie = headers["Set-Cookie"]
    assert f"wildlift_token={TOKEN}" in cookie and "HttpOnly" in cookie
    assert "SameSite=Strict" in cookie and "Path=/" in cookie


def test_cookie_alone_passes_without_a_new_cookie(gate):
    status, body, headers = _get(gate.port, "/x.js",
                                 {"Cookie": f"theme=dark; wildlift_token={TOKEN}"})
    assert (status, body) == (200, b"hello") and "Set-Cookie" not in headers


def test_oversized_head_is_refused(gate):
    status, _, _ = _get(gate.port, "/", {"X-Big": "a" * (HEAD_LIMIT + 10)})
    assert status == 431


def test_upstream_down_is_502():
    g = TokenGate("127.0.0.1", 0, _free_port(), TOKEN)
    g.start()
    try:
        assert _get(g.port, f"/?token={TOKEN}")[0] == 502
    finally:
        g.stop()


def test_busy_address_and_bad_token_are_input_errors(gate):
    with pytest.raises(InputError, match="cannot serve on 127.0.0.1"):
        TokenGate("127.0.0.1", gate.port, 1, TOKEN).start()
    with pytest.raises(InputError, match="token"):
        TokenGate("127.0.0.1", 0, 1, "a b;c")
    with pytest.raises(InputError, match="token"):
        TokenGate("127.0.0.1", 0, 1, "")


def test_websocket_passes_only_with_the_token():
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    g = TokenGate("127.0.0.1", 0, server.get_port(), TOKEN)
    g.start()
    try:
        protocol = [f"viser-v{viser.__version__}"]
        url = f"ws://127.0.0.1:{g.port}/"
        with connect(f"{url}?token={TOKEN}", subprotocols=protocol, open_timeout=10) as ws:
            assert ws.response.status_code == 101
            assert ws.recv(timeout=10)
        with connect(url, subprotocols=protocol, open_timeout=10,
                     additional_headers={"Cookie": f"wildlift_token={TOKEN}"}) as ws:
            assert ws.recv(timeout=10)
        with pytest.raises(InvalidStatus) as refused:
            connect(url, subprotocols=protocol, open_timeout=10)
        assert refused.value.response.status_code == 403
    finally:
        g.stop()
        server.stop()


@pytest.mark.parametrize(("host", "loopback"), [
    ("127.0.0.1", True), ("127.1.2.3", True), ("::1", True), ("[::1]", True),
    ("localhost", True), ("LocalHost", True), ("::ffff:127.0.0.1", True),
    ("0.0.0.0", False), ("::", False), ("192.168.1.20", False), ("10.0.0.1", False),
    ("example.org", False), ("", False),
])
def test_is_loopback(host, loopback):
    assert is_loopback(host) is loopback


def _wildlift() -> str:
    beside = Path(sys.executable).parent / "wildlift"
    found = str(beside) if beside.exists() else shutil.which("wildlift")
    if found is None:
        pytest.skip("no wildlift console script installed")
    return found


@pytest.mark.slow
def test_cli_on_any_address_serves_behind_a_printed_token(tmp_path):
    flight, store = tmp_path / "flight", tmp_path / "store"
    simulate(flight, "zebra-crossing", 0, frames=6, size=(320, 180))
    fitted_store(flight, store, "crossing")
    errors = tmp_path / "stderr.txt"
    with errors.open("w") as err:
        proc = subprocess.Popen(
            [_wildlift(), "annotate", "--store", str(store), "crossing", "--host", "0.0.0.0",
             "--port", str(_free_port())],
            stdout=subprocess.PIPE, stderr=err, text=True,
            env={k: v for k, v in os.environ.items() if k != "WILDLIFT_TOKEN"})
    lines: queue.Queue[str] = queue.Queue()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        match = None
        while match is None and time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1)
            except queue.Empty:
                assert proc.poll() is None, errors.read_text()
                continue
            match = re.search(r"annotating at http://([^:/]+):(\d+)/\?token=(\S+) ", line)
        assert match is not None, "no URL printed within 60 s"
        shown, port, token = match[1], int(match[2]), match[3]
        assert shown == socket.gethostname()
        assert _get(port)[0] == 403
        status, _, headers = _get(port, f"/?token={token}")
        assert status == 200 and f"wildlift_token={token}" in headers["Set-Cookie"]
        leaked = [p for p in store.rglob("*") if p.is_file() and token.encode() in p.read_bytes()]
        assert leaked == []
        record("security", "annotate on 0.0.0.0: served behind a printed token",
               without_token=403, with_token=status, token_in_store_files=len(leaked))
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            # A clean stop writes the views snapshot, a file and an fsync at a time: beside the
            # durability tests' fsync loops it twice took over 20 s (never when alone).
            proc.wait(timeout=90)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        reader.join(timeout=10)
        assert proc.stdout is not None
        proc.stdout.close()
    assert proc.returncode == 0, errors.read_text()  # Ctrl-C is a clean stop
