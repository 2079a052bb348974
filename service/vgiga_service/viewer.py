"""The browser viewer: `GET /viewer` (one page), its static files under `/viewer/assets/`,
and the example scenes it opens (`GET /viewer/examples`, `GET /viewer/examples/{name}.npy`).

The page is static: it calls the same public endpoints as any client (`/models`,
`/detect`), so the viewer adds no work to a detect request. Everything it loads comes from
this server (three.js is vendored under viewer_assets/vendor/, docs/viewer.md).
"""

from __future__ import annotations

import gzip
import json
from functools import cache
from pathlib import Path

from fastapi import APIRouter, FastAPI, Request
from fastapi.responses import FileResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles

from vgiga_service.errors import ErrorKind, ServiceError

ASSETS = Path(__file__).resolve().parent / "viewer_assets"
EXAMPLES = ASSETS / "examples"
# What the page may load: same origin only, no inline script (the page has none).
CSP = ("default-src 'self'; img-src 'self' data: blob:; style-src 'self'; "
       "script-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'")


@cache
def examples_index() -> dict:
    """index.json of the shipped examples (scripts/viewer_examples.py writes it)."""
    return json.loads((EXAMPLES / "index.json").read_text())


def example_entry(name: str) -> dict:
    for entry in examples_index()["examples"]:
        if entry["name"] == name:
            return entry
    known = ", ".join(e["name"] for e in examples_index()["examples"])
    raise ServiceError(ErrorKind.NOT_FOUND, f"no example {name!r} (known: {known})",
                       field="example")


def example_grid_bytes(name: str) -> bytes:
    """The example's `.npy` file, as `vgiga scene` wrote it."""
    return gzip.decompress((EXAMPLES / example_entry(name)["file"]).read_bytes())


def add_viewer(app: FastAPI) -> None:
    """Mount the viewer's routes on the REST app."""
    router = APIRouter(tags=["viewer"])

    @router.get("/viewer", summary="The 3D grasp viewer (an HTML page)")
    async def page() -> Response:
        return FileResponse(ASSETS / "index.html", media_type="text/html",
                            headers={"Content-Security-Policy": CSP,
                                     "Cache-Control": "no-cache"})

    @router.get("/viewer/", include_in_schema=False)
    async def page_slash(request: Request) -> Response:
        # The page's links are relative to /viewer: send /viewer/ there, query kept.
        query = f"?{request.url.query}" if request.url.query else ""
        return RedirectResponse(f"../viewer{query}", status_code=307)

    @router.get("/viewer/examples", summary="The example scenes the viewer ships")
    async def examples() -> Response:
        body = {"examples": [{k: v for k, v in e.items() if k != "file"}
                             for e in examples_index()["examples"]]}
        return Response(json.dumps(body), media_type="application/json")

    @router.get("/viewer/examples/{name}.npy", summary="One example's TSDF (.npy, 40^3 "
                "float32 in the wire encoding; send it to /detect as application/x-npy)")
    async def example(name: str, request: Request) -> Response:
        entry = example_entry(name)
        headers = {"Cache-Control": "max-age=3600", "Vary": "Accept-Encoding"}
        if "gzip" in request.headers.get("accept-encoding", "").lower():
            # Stored gzipped: sent as it is, the client inflates it.
            headers["Content-Encoding"] = "gzip"
            return Response((EXAMPLES / entry["file"]).read_bytes(),
                            media_type="application/x-npy", headers=headers)
        return Response(example_grid_bytes(name), media_type="application/x-npy",
                        headers=headers)

    app.include_router(router)
    app.mount("/viewer/assets", StaticFiles(directory=ASSETS), name="viewer-assets")
