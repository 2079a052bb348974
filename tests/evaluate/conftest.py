"""A live `vgiga serve` over random-initialised checkpoints, shared by the evaluation
tests; it reuses the service tests' server helper (tests/service/serverproc.py)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))
from serverproc import Server, start_server, write_version


@pytest.fixture(scope="module")
def model_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """models/vgiga/1 (stochastic) and models/giga/1 (deterministic), default vgiga."""
    root = tmp_path_factory.mktemp("models")
    write_version(root, "vgiga", 1, seed=0)
    write_version(root, "giga", 1, seed=0, model="giga")
    (root / "default").write_text("vgiga\n")
    return root


@pytest.fixture(scope="module")
def live_server(model_repo: Path, tmp_path_factory: pytest.TempPathFactory
                ) -> Iterator[Server]:
    s = start_server(model_repo, tmp_path_factory.mktemp("log") / "server.log")
    yield s
    s.stop()
