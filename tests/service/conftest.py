"""Fixtures: one model repository and one default server per session (modules that need
other settings start their own)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from serverproc import Server, demo_grid, start_server, write_version


@pytest.fixture(scope="session")
def repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """models/vgiga/1 (stochastic, no width) and models/giga/1 (deterministic, width)."""
    root = tmp_path_factory.mktemp("models")
    write_version(root, "vgiga", 1, seed=0)
    write_version(root, "giga", 1, seed=0, model="giga")
    (root / "default").write_text("vgiga\n")
    return root


@pytest.fixture(scope="session")
def server(repo: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start_server(repo, tmp_path_factory.mktemp("log") / "server.log")
    yield s
    s.stop()


@pytest.fixture(scope="session")
def tsdf() -> np.ndarray:
    return demo_grid()
