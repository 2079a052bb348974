"""`--ray ADDRESS`: an address where no cluster answers is one clear error at once (Ray
itself retries it for minutes with only warnings)."""

import socket
import time

import pytest

from vgiga_sim.cluster import check_reachable, start_ray
from vgiga_sim.datagen_runner import DatasetError


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dead_or_malformed_addresses_are_named() -> None:
    port = _closed_port()
    assert "no Ray cluster answers there" in check_reachable(f"127.0.0.1:{port}")
    assert "no Ray cluster answers there" in check_reachable(f"ray://127.0.0.1:{port}")
    for bad in ("127.0.0.1", "head:port", ":6379", "head:0", "head:70000"):
        assert "give HOST:PORT" in check_reachable(bad), bad
    assert check_reachable("auto") is None
    with socket.socket() as s:  # something listens: left to Ray
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert check_reachable(f"127.0.0.1:{s.getsockname()[1]}") is None


def test_start_ray_refuses_a_dead_address_quickly() -> None:
    t0 = time.monotonic()
    with pytest.raises(DatasetError, match=r"no Ray cluster answers there.*--ray local"):
        start_ray(f"127.0.0.1:{_closed_port()}", 1, DatasetError)
    assert time.monotonic() - t0 < 10
