"""`vgiga balance` on damaged data and `vgiga generate` on a file: a clear error naming
it, nothing written."""

from __future__ import annotations

import shutil

import pytest

from vgiga.synthetic import write_dataset
from vgiga_cli import main

pytestmark = pytest.mark.quick


def test_balance_names_a_damaged_manifest_or_scene_and_writes_nothing(tmp_path, capsys):
    good = write_dataset(tmp_path / "good", scenes=2, seed=1, grasps_per_scene=8,
                         occ_points=100)
    bad_json = tmp_path / "json"
    shutil.copytree(good, bad_json)
    (bad_json / "manifest.json").write_text("{bad")
    cut = tmp_path / "cut"
    shutil.copytree(good, cut)
    scene = sorted((cut / "scenes").glob("*.npz"))[0]
    scene.write_bytes(scene.read_bytes()[:300])
    for ds, says, named in ((bad_json, "not valid JSON", bad_json / "manifest.json"),
                            (cut, "not a readable scene file", scene)):
        assert main(["balance", str(ds)]) == 2
        err = capsys.readouterr().err
        assert says in err and str(named) in err and "Traceback" not in err
        assert not (ds / "splits").exists()
    assert main(["balance", str(good)]) == 0
    assert (good / "splits" / "balanced.json").is_file()


def test_generate_refuses_a_file_as_its_output_folder(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["generate", "--scene", "pile", "--grasps", "4", "--workers", "1",
                 "--out", str(afile)]) == 2
    assert f"{afile} is a file, not a folder" in capsys.readouterr().err
    assert afile.read_text() == "x"
