"""Shared fixtures of the model-core tests: a tiny synthetic dataset in the real format."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from vgiga.synthetic import write_dataset


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """4 box scenes x 24 grasp points, 2000 occupancy points each."""
    return write_dataset(tmp_path_factory.mktemp("tiny") / "ds", scenes=4, seed=3,
                         grasps_per_scene=24, occ_points=2000)


# One intra-op thread: the two cores are shared with the rest of the suite, and torch's
# thread barriers are an order of magnitude slower when the other thread is preempted.
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
