"""A real `vgiga serve` on the shipped models (models/) and headless Debian Chromium
driven by Playwright, for the viewer's browser tests.

Chromium comes from Debian's `chromium` package (`./run` installs it), never from
`playwright install`: the tests launch /usr/bin/chromium (or VGIGA_CHROMIUM)."""

from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from browserlib import REPO, PageLog
from serverproc import Server, start_server

CHROMIUM = os.environ.get("VGIGA_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run",
                 # WebGL on the CPU (SwiftShader): there is no GPU in CI.
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


@pytest.fixture(scope="session")
def viewer_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(REPO / "models", tmp_path_factory.mktemp("viewer-log") / "server.log",
                     "--grpc-port", "-1")
    yield s
    s.stop()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if not Path(CHROMIUM).is_file() and shutil.which(CHROMIUM) is None:
        pytest.fail(f"no Chromium at {CHROMIUM}: install Debian's chromium package "
                    "(`./run setup` does) or point VGIGA_CHROMIUM at one")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser: Any, viewer_server: Server) -> Iterator[tuple[Any, PageLog]]:
    context = browser.new_context(viewport={"width": 1200, "height": 760},
                                  accept_downloads=True)
    log = PageLog()
    # Every request of the context (pages and workers) is recorded; one for another
    # origin is also refused, so a test never reaches outside even when it fails.
    context.on("request", lambda r: log.requests.append(r.url))
    context.route(lambda url: not url.startswith(viewer_server.url + "/"),
                  lambda route: route.abort("blockedbyclient"))
    pg = context.new_page()
    pg.on("console", lambda m: log.errors.append(f"console: {m.text}")
          if m.type == "error" else None)
    pg.on("pageerror", lambda e: log.errors.append(f"page error: {e}"))
    yield pg, log
    context.close()
    assert not log.outside(viewer_server.url), "requests left the server"
