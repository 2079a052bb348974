"""deploy/probe.py, the containers' health check and wait-then-run, against a real HTTP
server on loopback whose status the test controls."""

from __future__ import annotations

import http.server
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from deployfiles import DEPLOY, free_port

PROBE = DEPLOY / "probe.py"


class _Handler(http.server.BaseHTTPRequestHandler):
    status = 503  # class-level: the tests flip it while the server runs

    def do_GET(self) -> None:
        self.send_response(type(self).status if self.path == "/readyz" else 404)
        self.end_headers()

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server() -> Iterator[tuple[str, type[_Handler]]]:
    handler = type("Handler", (_Handler,), {"status": 503})
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}", handler
    httpd.shutdown()
    httpd.server_close()


def _probe(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(PROBE), *args], capture_output=True, text=True,
                          timeout=timeout, check=False)


def test_single_check_follows_the_status(server: tuple[str, type[_Handler]]) -> None:
    url, handler = server
    handler.status = 200
    assert _probe(f"{url}/readyz").returncode == 0
    handler.status = 503
    bad = _probe(f"{url}/readyz")
    assert bad.returncode == 1 and "HTTP 503" in bad.stderr
    assert _probe(f"{url}/elsewhere").returncode == 1


def test_unreachable_server_fails() -> None:
    bad = _probe(f"http://127.0.0.1:{free_port()}/healthz", "--timeout", "1")
    assert bad.returncode == 1 and "refused" in bad.stderr.lower()


def test_wait_runs_the_command_once_ready(server: tuple[str, type[_Handler]],
                                          tmp_path: Path) -> None:
    url, handler = server
    marker = tmp_path / "ran"
    threading.Timer(1.5, lambda: setattr(handler, "status", 200)).start()
    start = time.monotonic()
    done = _probe("--wait", "20", "--interval", "0.2", f"{url}/readyz", "--",
                  sys.executable, "-c", f"open({str(marker)!r}, 'w').write('x'); exit(7)")
    assert time.monotonic() - start >= 1.4  # waited for the status flip
    assert done.returncode == 7  # the command replaced the probe: its exit code comes back
    assert marker.read_text() == "x"
    assert "ready after" in done.stderr


def test_wait_gives_up_and_does_not_run_the_command(server: tuple[str, type[_Handler]],
                                                    tmp_path: Path) -> None:
    url, _ = server
    marker = tmp_path / "ran"
    done = _probe("--wait", "1", "--interval", "0.2", f"{url}/readyz", "--",
                  sys.executable, "-c", f"open({str(marker)!r}, 'w')")
    assert done.returncode == 1
    assert not marker.exists()
    assert "not ready after" in done.stderr


def test_command_without_wait_is_refused() -> None:
    bad = _probe("http://127.0.0.1:1/healthz", "--", "true")
    assert bad.returncode == 2 and "--wait" in bad.stderr
