"""A small blocking HTTP/1.1 client for the SDK's REST transport (standard library only).

Why not httpx: a detect call is one ~256 kB POST and a ~2 kB JSON answer, and the
server's own work besides inference is ~1.5 ms. httpx added ~1.5 ms per call on top of
that on the 2-core reference machine; `http.client` on a kept-alive socket adds ~0.5 ms
(`benchmarks/bench_service.py` measures what the whole service adds per request).

One keep-alive connection per calling thread, so one `Client` may be shared by threads.
A request that finds its reused connection closed by the server (an idle keep-alive
timeout) is sent once more on a new connection; every vgiga call is safe to repeat
(detect is stateless, reload rescans).
"""

from __future__ import annotations

import http.client
import json
import threading
import urllib.parse
from dataclasses import dataclass, field
from typing import Any

from vgiga_client import errors


@dataclass
class Reply:
    status: int
    headers: dict[str, str]  # lower-case names
    content: bytes = field(repr=False)

    @property
    def text(self) -> str:
        return self.content.decode("utf-8", errors="replace")

    def json(self) -> Any:
        return json.loads(self.content)


# A reused keep-alive connection the server has closed fails with one of these before
# any answer arrives; the request is then repeated once on a fresh connection.
_STALE = (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError,
          ConnectionAbortedError)


class HttpSession:
    """Requests to one base URL ("http://host:port[/prefix]" or https)."""

    def __init__(self, base_url: str, timeout: float) -> None:
        u = urllib.parse.urlsplit(base_url)
        if u.scheme not in ("http", "https") or not u.hostname:
            raise ValueError(f"not an http(s) URL: {base_url!r}")
        self.base_url = base_url.rstrip("/")
        self._https = u.scheme == "https"
        self._host = u.hostname
        self._port = u.port
        self._prefix = u.path.rstrip("/")
        self.timeout = timeout
        self._lock = threading.Lock()
        self._conns: dict[threading.Thread, http.client.HTTPConnection] = {}
        self._closed = False

    def close(self) -> None:
        with self._lock:
            self._closed = True
            conns, self._conns = list(self._conns.values()), {}
        for c in conns:
            c.close()

    def _conn(self) -> tuple[http.client.HTTPConnection, bool]:
        """This thread's connection and whether it was used before."""
        me = threading.current_thread()
        with self._lock:
            if self._closed:
                raise errors.ConnectionFailed(f"the client for {self.base_url} is closed",
                                              code="unavailable")
            conn = self._conns.get(me)
            if conn is not None:
                return conn, conn.sock is not None
            for t in [t for t in self._conns if not t.is_alive()]:
                self._conns.pop(t).close()
            cls = http.client.HTTPSConnection if self._https else http.client.HTTPConnection
            conn = cls(self._host, self._port, timeout=self.timeout)
            self._conns[me] = conn
            return conn, False

    def _drop(self, conn: http.client.HTTPConnection) -> None:
        conn.close()
        with self._lock:
            if self._conns.get(threading.current_thread()) is conn:
                del self._conns[threading.current_thread()]

    def request(self, method: str, path: str, *, body: bytes | None = None,
                params: dict[str, str] | None = None, headers: dict[str, str] | None = None,
                timeout: float | None = None) -> Reply:
        """One request; socket timeouts raise DeadlineExceeded, other transport failures
        ConnectionFailed. `timeout` (s) bounds each wait on the socket."""
        target = self._prefix + path
        if params:
            target += "?" + urllib.parse.urlencode(params)
        for attempt in (0, 1):
            conn, reused = self._conn()
            wait = self.timeout if timeout is None else timeout
            conn.timeout = wait
            if conn.sock is not None:
                conn.sock.settimeout(wait)
            try:
                conn.request(method, target, body=body, headers=headers or {})
                resp = conn.getresponse()
                content = resp.read()
            except TimeoutError as exc:
                self._drop(conn)
                raise errors.DeadlineExceeded(f"no answer in time from {self.base_url}: "
                                              f"{exc or 'timed out'}",
                                              code="deadline_exceeded") from None
            except _STALE as exc:
                self._drop(conn)
                if reused and attempt == 0:
                    continue
                raise errors.ConnectionFailed(f"cannot reach {self.base_url}: {exc!r}",
                                              code="unavailable") from None
            except (OSError, http.client.HTTPException) as exc:
                self._drop(conn)
                raise errors.ConnectionFailed(f"cannot reach {self.base_url}: {exc!r}",
                                              code="unavailable") from None
            if resp.will_close:
                self._drop(conn)
            return Reply(resp.status, {k.lower(): v for k, v in resp.getheaders()}, content)
        raise AssertionError("unreachable")
