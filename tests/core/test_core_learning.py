"""A model trained briefly on one scene ranks grasps on the objects above grasps on the
bare table (free space above the table inside the near-surface band)."""

from __future__ import annotations

import json

import numpy as np
import torch

from vgiga.checkpoint import CheckpointConfig, export_model, load_model_version
from vgiga.dataset import GraspDataset, read_dataset
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.models import build_model, default_config
from vgiga.synthetic import MAX_DEPTH, Box, analytic_tsdf, write_dataset
from vgiga_proto import grid


def _scene_batch(ds: GraspDataset, rows: np.ndarray) -> dict[str, torch.Tensor]:
    """One item holding G grasps of the one scene (one encoder pass per step)."""
    items = [ds[int(i)] for i in rows]
    batch = {k: torch.stack([it[k] for it in items]).unsqueeze(0)
             for k in items[0] if k not in ("tsdf", "occ_points", "occ_labels")}
    for k in ("tsdf", "occ_points", "occ_labels"):
        batch[k] = items[0][k].unsqueeze(0)
    return batch


def test_trained_model_prefers_grasps_on_objects(tmp_path):
    ds_dir = write_dataset(tmp_path / "one", scenes=1, seed=21, grasps_per_scene=320,
                           occ_points=3000)
    spec = json.loads(next((ds_dir / "scenes").glob("*.json")).read_text())
    boxes = [Box(tuple(o["center"]), tuple(o["half_extents"]), o["yaw"])
             for o in spec["objects"]]
    arrays = read_dataset(ds_dir)
    ds = GraspDataset(arrays, np.arange(arrays.label.size), 512, seed=0)
    torch.manual_seed(0)
    model = build_model(default_config("giga"))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    for step in range(120):
        ds.set_epoch(step)
        batch = _scene_batch(ds, rng.choice(arrays.label.size, 48, replace=False))
        out = model.loss(batch, None)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
    export_model(model, CheckpointConfig(model.cfg), tmp_path / "giga" / "1")
    m = load_model_version(tmp_path / "giga" / "1")

    vol = TsdfVolume(analytic_tsdf(boxes))
    raw, index = m.detector.raw_samples(vol, DetectParams())
    q = raw.quality.numpy()[:, 0]
    dist = np.min([b.sdf(grid.voxel_centers(index)) for b in boxes], axis=0)
    near, far = dist < 0.02, dist > 0.06  # far: the bare table, away from every box
    assert near.sum() > 100 and far.sum() > near.sum()
    assert q[near].mean() > q[far].mean() + 0.2, (q[near].mean(), q[far].mean())
    # A grasp succeeds up to MAX_DEPTH in front of a face (the label rule of
    # vgiga.synthetic.trial), and a detected centre is a voxel centre, up to half a voxel
    # diagonal from the grasp point it stands for: so "on a box" is this far at most.
    on_box = MAX_DEPTH + grid.VOXEL_SIZE * np.sqrt(3) / 2
    base_rate = (dist < on_box).mean()
    assert base_rate < 0.5, base_rate
    res = m.detect(vol, DetectParams(min_quality=0.0, max_grasps=5))
    top = grid.voxel_centers(np.array([g.center for g in res.grasps]))
    assert len(top) == 5
    # The best-ranked grasps are on the boxes, although most band centres are not (all 5
    # by chance: probability < 0.5 ** 5 = 0.03).
    top_dist = np.min([b.sdf(top) for b in boxes], axis=0)
    assert (top_dist < on_box).all(), (top_dist, on_box)
