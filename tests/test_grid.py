import numpy as np
import pytest

from vgiga_proto import grid

pytestmark = pytest.mark.quick


def test_voxel_centre_convention_round_trips():
    idx = np.array([[0, 0, 0], [39, 20, 7]])
    centres = grid.voxel_centers(idx)
    np.testing.assert_allclose(centres[0], [0.00375] * 3)
    np.testing.assert_array_equal(grid.world_to_index(centres), idx)
    n = grid.world_to_normalized(centres)
    np.testing.assert_allclose(n[0], [(0.5 / 40) - 0.5] * 3)
    np.testing.assert_allclose(grid.normalized_to_world(n), centres)


def test_origin_and_voxel_size_are_honoured():
    origin = np.array([1.0, -2.0, 0.5])
    c = grid.voxel_centers([1, 2, 3], origin=origin, voxel_size=0.01)
    np.testing.assert_allclose(c, [1.015, -1.975, 0.535])
    np.testing.assert_array_equal(grid.world_to_index(c, origin, 0.01), [1, 2, 3])


def test_wire_encoding():
    t = np.array([-1.0, -0.99, -0.5, 0.0, 0.5, 0.979, 0.98, 1.0])
    enc = grid.encode_tsdf(t)
    np.testing.assert_allclose(enc, [0, 0, 0.25, 0.5, 0.75, (0.979 + 1) / 2, 0, 0], rtol=1e-6)
    w = np.array([0, 1, 1, 1, 1, 1, 1, 1])
    assert grid.encode_tsdf(t, w)[3] == 0.5
    assert grid.encode_tsdf(np.zeros(1), np.zeros(1))[0] == 0.0
