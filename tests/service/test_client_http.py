"""The SDK's REST transport (`vgiga_client.http`): keep-alive connections shared safely by
threads, a connection the server closed while idle is replaced without the caller seeing
it, and socket failures become the SDK's typed errors.

The vgiga server on loopback for the real cases; a standard-library HTTP server where a
case needs a server that misbehaves on purpose (closes after answering, answers late)."""

from __future__ import annotations

import http.server
import select
import socket
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import ClassVar

import numpy as np
import pytest
from serverproc import FAST, Server

from vgiga_client import Client, ConnectionFailed, DeadlineExceeded, ServerError
from vgiga_client.http import HttpSession


def test_one_client_shared_by_threads_gives_the_sequential_answers(
        server: Server, tsdf: np.ndarray) -> None:
    seeds = list(range(8))
    with Client(server.url) as c:
        alone = [c.detect(tsdf, **dict(FAST, seed=s)).grasps for s in seeds]
        with ThreadPoolExecutor(4) as pool:
            shared = list(pool.map(lambda s: c.detect(tsdf, **dict(FAST, seed=s)).grasps,
                                   seeds))
        assert len(c._t.http._conns) <= 5  # type: ignore[union-attr]  # one per thread
    assert shared == alone


def wait_closed_by_peer(sock: socket.socket | None, timeout: float) -> None:
    """Wait until the other end of the idle connection `sock` has closed it (it reads as
    end of file), failing after `timeout` s."""
    assert sock is not None, "no connection was kept alive"
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        assert left > 0, f"the server did not close the idle connection in {timeout} s"
        if select.select([sock], [], [], left)[0]:
            assert sock.recv(1, socket.MSG_PEEK) == b"", "unexpected bytes on an idle socket"
            return


def test_a_connection_the_server_closed_when_idle_is_replaced(server: Server,
                                                              tsdf: np.ndarray) -> None:
    # uvicorn closes a keep-alive connection after 5 s without a request (its default
    # timeout_keep_alive, which the server does not change): that wait is the case under
    # test, so it is waited for on the socket, not shortened.
    with Client(server.url) as c:
        first = c.detect(tsdf, **FAST)
        conn = c._t.http._conns[threading.current_thread()]  # type: ignore[union-attr]
        wait_closed_by_peer(conn.sock, 30.0)
        again = c.detect(tsdf, **FAST)
    assert again.grasps == first.grasps
    assert c._t.http._conns == {}  # type: ignore[union-attr]  # closed with the client
    assert conn.sock is None


class _Misbehaving(http.server.BaseHTTPRequestHandler):
    """/close: answers, then drops the connection without saying so (as an idle timeout
    does); /slow: answers once the test sets `release` (after its client gave up); /drop:
    closes without answering; /html: a web page; /redirect: 307; anything else:
    {"ok": true}."""

    protocol_version = "HTTP/1.1"
    seen: ClassVar[list[str]] = []
    connections: ClassVar[set[tuple[str, int]]] = set()
    release: ClassVar[threading.Event] = threading.Event()

    def log_message(self, *args: object) -> None:
        pass

    def do_POST(self) -> None:
        self.rfile.read(int(self.headers.get("Content-Length", 0)))
        self.do_GET()

    def do_GET(self) -> None:
        type(self).seen.append(self.path)
        type(self).connections.add(self.client_address)
        if self.path.startswith("/p/drop"):
            self.close_connection = True
            return
        if self.path.startswith("/p/slow"):
            type(self).release.wait(30)
        body, kind, status = b'{"ok": true}', "application/json", 200
        if self.path.startswith("/p/html"):  # a proxy's or another service's page
            body, kind = b"<html><body>Welcome</body></html>", "text/html"
        if self.path.startswith("/p/redirect"):
            body, status = b"", 307
        self.send_response(status)
        if status == 307:
            self.send_header("Location", "/elsewhere")
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)
        if self.path.startswith("/p/close"):
            self.wfile.flush()
            self.connection.shutdown(socket.SHUT_RDWR)
            self.close_connection = True


@pytest.fixture
def odd_server() -> Iterator[str]:
    _Misbehaving.seen, _Misbehaving.connections = [], set()
    _Misbehaving.release = threading.Event()
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Misbehaving)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/p"
    _Misbehaving.release.set()
    srv.shutdown()
    srv.server_close()


def test_stale_keep_alive_is_retried_once_on_a_new_connection(odd_server: str) -> None:
    s = HttpSession(odd_server, timeout=5.0)
    assert s.request("GET", "/close", params={"q": "a b"}).json() == {"ok": True}
    wait_closed_by_peer(s._conns[threading.current_thread()].sock, 10.0)
    assert s.request("GET", "/close").json() == {"ok": True}
    assert _Misbehaving.seen == ["/p/close?q=a+b", "/p/close"]
    assert len(_Misbehaving.connections) == 2
    s.close()


def test_a_fresh_connection_that_fails_is_not_retried(odd_server: str) -> None:
    s = HttpSession(odd_server, timeout=5.0)
    with pytest.raises(ConnectionFailed, match="cannot reach"):
        s.request("GET", "/drop")
    assert _Misbehaving.seen == ["/p/drop"]
    s.close()


def test_a_late_answer_is_a_deadline_and_the_session_recovers(odd_server: str) -> None:
    s = HttpSession(odd_server, timeout=5.0)
    with pytest.raises(DeadlineExceeded, match="no answer in time"):
        s.request("GET", "/slow", timeout=0.2)
    _Misbehaving.release.set()  # the answer comes now, late, on the abandoned connection
    assert s.request("GET", "/fine").json() == {"ok": True}
    s.close()
    with pytest.raises(ConnectionFailed, match="closed"):
        s.request("GET", "/fine")


def test_nothing_listening_is_connection_failed() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with Client(f"http://127.0.0.1:{port}", timeout=2.0) as c:
        assert not c.ready()
        with pytest.raises(ConnectionFailed, match="cannot reach"):
            c.models()
    with pytest.raises(ValueError, match="not an http"):
        HttpSession("ftp://example.org", timeout=1.0)


def test_an_answer_that_is_not_vgiga_json_is_a_server_error(odd_server: str,
                                                             tsdf: np.ndarray) -> None:
    for base, says in (("", "KeyError"), ("/html", "JSONDecodeError"),
                       ("/redirect", "HTTP 307")):
        with Client(odd_server + base) as c:
            with pytest.raises(ServerError, match=says):
                c.models()
            with pytest.raises(ServerError, match=says):
                c.detect(tsdf, **FAST)
