"""Shared helpers of the data-generation tests: a box mesh written as an OBJ file."""

from __future__ import annotations

from pathlib import Path

import pytest


def write_box_obj(path: Path, size: tuple[float, float, float]) -> Path:
    """An axis-aligned box of `size` (m) centred at the origin, as one OBJ part."""
    hx, hy, hz = (s / 2 for s in size)
    corners = [(x, y, z) for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)]
    faces = [(1, 3, 4), (1, 4, 2), (5, 6, 8), (5, 8, 7), (1, 2, 6), (1, 6, 5),
             (3, 7, 8), (3, 8, 4), (1, 5, 7), (1, 7, 3), (2, 4, 8), (2, 8, 6)]
    lines = ["o box"] + [f"v {x} {y} {z}" for x, y, z in corners]
    lines += [f"f {a} {b} {c}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def box_obj(tmp_path: Path):
    """Factory: box_obj(name, (sx, sy, sz)) -> path of a new box OBJ in tmp_path."""
    return lambda name, size: write_box_obj(tmp_path / f"{name}.obj", size)
