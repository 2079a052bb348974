"""The dataset reader and the augmentation (consistent in voxels and metres)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vgiga.dataset import (
    DatasetError,
    GraspDataset,
    augment_transform,
    augment_tsdf,
    read_dataset,
    split_rows,
)
from vgiga.synthetic import longest_run_middle
from vgiga_proto import grid

pytestmark = pytest.mark.quick


def test_reads_the_format(tiny_dataset):
    a = read_dataset(tiny_dataset)
    assert a.tsdf.shape == (4, 40, 40, 40) and a.tsdf.dtype == np.float16
    assert a.label.shape == (96,) and a.yaw_quat.shape == (96, 6, 4)
    assert 0 < a.label.mean() < 1
    # the single label is 'some yaw succeeded'
    np.testing.assert_array_equal(a.label.astype(bool), a.yaw_success.any(1))
    # quat is one of the yaw orientations (a successful one for positives)
    for g in np.flatnonzero(a.label)[:10]:
        d = np.abs(a.yaw_quat[g] @ a.quat[g])
        assert d.max() > 1 - 1e-5 and a.yaw_success[g, int(d.argmax())]


def test_items_are_normalised_and_deterministic(tiny_dataset):
    a = read_dataset(tiny_dataset)
    ds = GraspDataset(a, np.arange(10), 300, seed=0)
    x, y = ds[3], ds[3]
    assert all((x[k] == y[k]).all() for k in x)
    np.testing.assert_allclose(x["pos"].numpy(), grid.world_to_normalized(a.pos[3]), atol=1e-6)
    assert x["occ_points"].shape == (300, 3) and (x["occ_points"].abs() <= 0.6).all()
    ds.set_epoch(1)
    assert not (ds[3]["occ_points"] == x["occ_points"]).all()


@pytest.mark.parametrize("k,dz", [(1, 0), (2, 3), (3, -2), (0, 5)])
def test_augmentation_moves_tsdf_points_and_rotations_together(tiny_dataset, k, dz):
    a = read_dataset(tiny_dataset)
    tsdf = a.tsdf[0].astype(np.float32)
    rot, t = augment_transform(k, dz)
    out = augment_tsdf(tsdf, k, dz)
    # every voxel centre maps to the voxel centre that now holds its value
    idx = np.argwhere(tsdf > 0)
    moved = grid.voxel_centers(idx) @ rot.T + t
    j = grid.world_to_index(moved)
    inside = ((j >= 0) & (j < 40)).all(1)
    np.testing.assert_allclose(grid.voxel_centers(j[inside]), moved[inside], atol=1e-9)
    np.testing.assert_array_equal(out[tuple(j[inside].T)], tsdf[tuple(idx[inside].T)])
    # the dataset applies the same transform to the grasp (metres) and its rotation
    ds = GraspDataset(a, np.arange(a.label.size), 50, seed=0, augment=True)
    for i in range(5):
        item = ds[i]
        p = grid.normalized_to_world(item["pos"].numpy().astype(np.float64))
        z = p[2] / grid.VOXEL_SIZE
        assert 6 <= z < 35
        # the grasp keeps its distance to the table in the augmented frame only via dz;
        # its offset from the vertical axis through the centre keeps its length
        c = np.array([0.15, 0.15])
        assert np.linalg.norm(p[:2] - c) == pytest.approx(np.linalg.norm(a.pos[i, :2] - c),
                                                          abs=1e-5)
        q0 = Rotation.from_quat(a.quat[i])
        q1 = Rotation.from_quat(item["rotations"][0].numpy())
        turn = q1 * q0.inv()
        assert abs(turn.as_rotvec()[:2]).max() < 1e-4  # a turn about z only
        ang = np.rad2deg(turn.magnitude())
        assert min(abs(ang - v) for v in (0, 90, 180)) < 1e-3


def test_split_is_by_scene_and_seeded(tiny_dataset):
    a = read_dataset(tiny_dataset)
    tr, va = split_rows(a, 0.25, seed=0)
    assert set(a.grasp_scene[tr]).isdisjoint(a.grasp_scene[va]) and len(va) == 24
    tr2, va2 = split_rows(a, 0.25, seed=0)
    assert (va == va2).all() and (tr == tr2).all()


def test_selection_and_bad_datasets(tiny_dataset, tmp_path):
    d = tmp_path / "ds"
    shutil.copytree(tiny_dataset, d)
    (d / "splits").mkdir()
    ids = sorted(p.stem for p in (d / "scenes").glob("*.npz"))
    (d / "splits" / "clean.json").write_text(json.dumps(
        {"format": "vgiga-selection", "selection": "clean", "grasps": [[ids[1], 3], [ids[1], 5]]}))
    a = read_dataset(d, "clean")
    assert a.scene_ids == [ids[1]] and list(a.grasp_index) == [3, 5]
    with pytest.raises(DatasetError, match="not found"):
        read_dataset(d, "balanced")
    m = json.loads((d / "manifest.json").read_text())
    (d / "manifest.json").write_text(json.dumps({**m, "format_version": 2}))
    with pytest.raises(DatasetError, match="version 1"):
        read_dataset(d)
    with pytest.raises(DatasetError, match="no manifest"):
        read_dataset(tmp_path)
    (d / "manifest.json").write_text(json.dumps(m))
    with np.load(d / "scenes" / f"{ids[0]}.npz") as z:
        data = dict(z)
    data["quat"] = data["quat"][:, :3]
    np.savez_compressed(d / "scenes" / f"{ids[0]}.npz", **data)
    with pytest.raises(DatasetError, match="quat has shape"):
        read_dataset(d)


def test_longest_run_middle_wraps_around():
    s = np.array([1, 0, 0, 0, 1, 1], bool)  # run 4,5,0 wraps: middle is 5
    assert longest_run_middle(s) == 5
    assert longest_run_middle(np.array([0, 1, 1, 0, 0, 0], bool)) == 1
    assert longest_run_middle(np.zeros(6, bool)) is None
    assert longest_run_middle(np.ones(6, bool)) == 2
    assert longest_run_middle(np.array([1, 1, 0, 1, 1, 0], bool)) == 0  # tie: smaller start
