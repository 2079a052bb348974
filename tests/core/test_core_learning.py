"""A model trained briefly on one scene ranks grasps on the objects above grasps on the
bare table (free space above the table inside the near-surface band)."""

from __future__ import annotations

import numpy as np

from vgiga.checkpoint import load_model_version
from vgiga.config import ModelConfig, TrainConfig
from vgiga.grasps import DetectParams, TsdfVolume
from vgiga.synthetic import Box, write_dataset
from vgiga.train import train
from vgiga_proto import grid


def test_trained_model_prefers_grasps_on_objects(tmp_path):
    ds = write_dataset(tmp_path / "one", scenes=1, seed=21, grasps_per_scene=400,
                       occ_points=3000)
    spec = __import__("json").loads(next((ds / "scenes").glob("*.json")).read_text())
    boxes = [Box(tuple(o["center"]), tuple(o["half_extents"]), o["yaw"])
             for o in spec["objects"]]
    cfg = TrainConfig(
        dataset=str(ds), epochs=6, batch_size=16, lr=1e-3, val_fraction=0.0, occ_points=256,
        model=ModelConfig(name="giga", c_dim=16, unet_start_filters=8, hidden=32),
    )
    train(cfg, tmp_path / "run", progress=False)
    m = load_model_version(tmp_path / "run" / "last")
    from vgiga.synthetic import analytic_tsdf

    vol = TsdfVolume(analytic_tsdf(boxes))
    raw, index = m.detector.raw_samples(vol, DetectParams())
    q = raw.quality.numpy()[:, 0]
    pos = grid.voxel_centers(index)
    dist = np.min([b.sdf(pos) for b in boxes], axis=0)
    near, far = dist < 0.02, dist > 0.06  # far: the bare table, away from every box
    assert near.sum() > 100 and far.sum() > 100
    assert q[near].mean() > q[far].mean() + 0.2, (q[near].mean(), q[far].mean())
    res = m.detect(vol, DetectParams(min_quality=0.0, max_grasps=10))
    top = grid.voxel_centers(np.array([g.center for g in res.grasps]))
    assert len(top) == 10
    assert (np.min([b.sdf(top) for b in boxes], axis=0) < 0.04).all()
