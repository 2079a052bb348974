"""`vgiga scene` end to end, through the real CLI dispatcher."""

from __future__ import annotations

import numpy as np

from vgiga_cli import main
from vgiga_proto import grid
from vgiga_sim.scenes import SceneSpec


def test_sim_scene_command_writes_spec_tsdf_and_picture(tmp_path, capsys) -> None:
    out = tmp_path / "scene"
    assert main(["scene", "--kind", "packed", "--seed", "3", "--count", "4",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    spec = SceneSpec.load(out / "scene.json")
    assert spec.kind == "packed" and spec.object_set == "household/packed/test" and spec.seed == 3
    assert f"{len(spec.objects)} objects" in printed and "render+fuse" in printed
    values = np.load(out / "tsdf.npy")
    assert values.dtype == np.float32 and values.shape == grid.SHAPE
    assert values.min() >= 0.0 and values.max() <= 1.0
    assert ((values > 0.45) & (values < 0.55)).sum() > 100  # a surface was fused
    assert (out / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*"))  # no temporary files left behind

    again = tmp_path / "again"
    assert main(["scene", "--from-spec", str(out / "scene.json"), "--out", str(again)]) == 0
    np.testing.assert_allclose(np.load(again / "tsdf.npy"), values, atol=1e-5)


def test_sim_scene_command_reports_bad_input(tmp_path, capsys) -> None:
    assert main(["scene", "--kind", "heap", "--out", str(tmp_path)]) == 2
    assert "unknown scene kind 'heap'" in capsys.readouterr().err
    assert main(["scene", "--objects", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert "unknown object set" in capsys.readouterr().err
    assert main(["scene", "--noise", "salt", "--out", str(tmp_path)]) == 2
    assert "unknown depth noise 'salt'" in capsys.readouterr().err
    assert main(["scene", "--views", "circle:x", "--out", str(tmp_path)]) == 2
    assert "--views" in capsys.readouterr().err
    assert main(["scene", "--seed", "-1", "--out", str(tmp_path)]) == 2
    assert "--seed must be >= 0, got -1" in capsys.readouterr().err
    (tmp_path / "a_file").write_text("x")
    assert main(["scene", "--out", str(tmp_path / "a_file")]) == 2
    assert f"{tmp_path / 'a_file'} is a file, not a folder" in capsys.readouterr().err
    assert main(["scene", "--out", str(tmp_path / "a_file" / "below")]) == 2
    assert f"{tmp_path / 'a_file'} is a file, not a folder" in capsys.readouterr().err
