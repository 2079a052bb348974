"""Shared by the viewer's browser tests and their fixtures."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


class PageLog:
    """Every request the page made, and every console error or uncaught exception."""

    def __init__(self) -> None:
        self.requests: list[str] = []
        self.errors: list[str] = []

    def outside(self, origin: str) -> list[str]:
        return [u for u in self.requests
                if not (u.startswith(origin + "/") or u.startswith(("blob:", "data:")))]
