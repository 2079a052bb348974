"""Every registered scene kind makes a valid scene record (tiny, in-process)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from vgiga_sim.datagen import YAW_COUNT, GenerateConfig, SceneMaker
from vgiga_sim.scenes import SceneSpec, list_scene_kinds


@pytest.mark.parametrize("kind", list_scene_kinds())
def test_every_scene_kind_makes_a_record(kind):
    maker = SceneMaker(GenerateConfig(kind, None, master_seed=7, num_scenes=1,
                                      grasps_per_scene=6, occ_points=500, noise="none"))
    try:
        result = maker.make(0)
    finally:
        maker.close()
    spec = SceneSpec.from_json(result.spec_json)
    assert spec.kind == kind and spec.objects and spec.object_set.endswith("/train")
    with np.load(io.BytesIO(result.npz)) as d:
        assert d["yaw_outcome"].shape == (6, YAW_COUNT)
        assert d["occ_labels"].any() and not d["occ_labels"].all()
        assert (d["tsdf"] > 0).any()
        lower, upper = d["occ_points"].min(axis=0), d["occ_points"].max(axis=0)
        assert np.all(upper - lower > 0.02)  # the objects' box plus 2 cm margins
    assert result.counts["grasp_points"] == 6 and result.counts["trials"] == 6 * YAW_COUNT
