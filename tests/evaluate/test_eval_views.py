"""`vgiga evaluate --input depth` and `--view`: sending the depth images instead of the
harness's TSDF plays the same rounds (the server fuses with the same code), and the cap
views run rounds on the same scenes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from evalsetup import eval_config

from vgiga_sim import evaluate


def _steps(out, model: str = "vgiga") -> list[dict]:
    return json.loads((out / "rounds" / model / "0-0.json").read_text())["steps"]


def test_depth_input_plays_the_rounds_the_tsdf_input_plays(live_server, tmp_path):
    runs = {}
    for kind in ("tsdf", "depth"):
        out = tmp_path / kind
        runs[kind] = evaluate.run_evaluation(eval_config(live_server.url, out, models=["vgiga"],
                                                         input=kind))
        assert json.loads((out / "config.json").read_text())["input"] == kind
    a, b = _steps(tmp_path / "tsdf"), _steps(tmp_path / "depth")
    assert len(a) == len(b) > 0
    for x, y in zip(a, b, strict=True):
        assert x["outcome"] == y["outcome"]
        np.testing.assert_allclose(x["position"], y["position"], atol=5e-4)
        assert x["center"] == y["center"]
    assert runs["tsdf"]["vgiga"]["gsr"] == runs["depth"]["vgiga"]["gsr"]


@pytest.mark.parametrize("view", ["random", "multi"])
def test_cap_views_run_rounds_on_the_same_scenes(live_server, tmp_path, view):
    out = tmp_path / view
    summary = evaluate.run_evaluation(eval_config(live_server.url, out, models=["vgiga"],
                                                  view=view))
    rec = json.loads((out / "rounds" / "vgiga" / "0-0.json").read_text())
    side = evaluate.run_evaluation(eval_config(live_server.url, tmp_path / "side",
                                               models=["vgiga"]))
    side_rec = json.loads((tmp_path / "side" / "rounds" / "vgiga" / "0-0.json").read_text())
    assert rec["objects"] == side_rec["objects"] >= 1  # the same scene
    assert rec["attempts"] == len(rec["steps"]) and summary["vgiga"]["rounds"] == 1
    assert side["vgiga"]["rounds"] == 1
    with pytest.raises(evaluate.EvaluationError, match=f"view: was '{view}'"):
        evaluate.run_evaluation(eval_config(live_server.url, out, models=["vgiga"]))
