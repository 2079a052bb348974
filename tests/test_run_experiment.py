"""scripts/run_experiment.py and experiments/: every declaration is valid (a known model,
a valid config, datasets with a manifest, flags the `vgiga` commands take), bad ones fail
naming what is wrong, a dry run prints the commands in order, and a tiny declaration
really trains and exports, a rerun continuing instead of starting over."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from scripts_loader import load_script

from vgiga.checkpoint import load_model_version
from vgiga.models import known_models
from vgiga.synthetic import write_dataset

ROOT = Path(__file__).resolve().parents[1]
DECLARATIONS = sorted((ROOT / "experiments").glob("*.toml"))
SCRIPT = ROOT / "scripts" / "run_experiment.py"


@pytest.fixture(scope="module")
def runner():
    return load_script("run_experiment")


@pytest.fixture(scope="module")
def flags_of(runner):
    """The flags each `vgiga` subcommand documents in its --help."""
    cache: dict[str, str] = {}

    def get(command: str) -> str:
        if command not in cache:
            res = subprocess.run([*runner.vgiga_command(), command, "--help"],
                                 capture_output=True, text=True, timeout=120)
            assert res.returncode == 0, res.stderr
            cache[command] = res.stdout
        return cache[command]
    return get


def test_the_shipped_recipes_are_declared() -> None:
    names = {p.stem for p in DECLARATIONS}
    assert {"giga-4", "vgiga-4", "vgiga-cvae-4", "vgiga-cvae-5"} <= names
    assert len(names) >= 10


@pytest.mark.parametrize("path", DECLARATIONS, ids=lambda p: p.stem)
def test_every_declaration_is_valid(runner, flags_of, path: Path, tmp_path: Path) -> None:
    exp = runner.load(path)
    assert exp["model"] in known_models()
    assert exp["summary"] and exp["outputs"]
    for name in runner.datasets(exp):
        assert (ROOT / "docs" / "datasets" / f"{name}.manifest.json").is_file(), (
            f"{path.name}: dataset {name!r} has no manifest in docs/datasets/")
    if "ship" in exp:
        assert exp["ship"]["name"] == exp["model"]
        assert (ROOT / "models" / exp["ship"]["name"] / str(exp["ship"]["version"])).is_dir()
    steps = runner.plan(path, exp, tmp_path / "data", tmp_path / "runs", tmp_path / "models")
    for step in steps:
        if step.kind in ("run", "serve"):
            assert step.argv[0] == "vgiga"
            help_text = flags_of(step.argv[1])
            for arg in step.argv[2:]:
                if arg.startswith("--"):
                    assert arg in help_text, f"{path.name}: vgiga {step.argv[1]} has no {arg}"


def _declare(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "exp.toml"
    path.write_text(text)
    return path


GOOD = """summary = "tiny"
model = "vgiga-cvae"
set = { latent_dim = 16 }
outputs = "here"
[[stage]]
name = "one"
dataset = "mixed6"
lr = 5e-4
"""


@pytest.mark.parametrize("edit, message", [
    (("model = \"vgiga-cvae\"", "model = \"vgn\""), "model 'vgn' is not registered"),
    (("latent_dim = 16", "latent_size = 16"), "set: "),
    (("latent_dim = 16", "latent_block = 7"), "latent_block"),
    (("lr = 5e-4", "lr = 5e-4\nepoch = 3"), "stage 1: unknown key(s) epoch"),
    (("lr = 5e-4", ""), "stage 1: 'lr' is required"),
    (("lr = 5e-4", "lr = 5e-4\ninit = \"zero\""), "init 'zero' is no earlier stage"),
    (("lr = 5e-4", "lr = \"fast\""), "'lr' has the wrong type"),
    (("outputs = \"here\"", "outputs = \"here\"\n[ship]\nname = \"x\""), "ship needs"),
    (("summary = \"tiny\"", "summary = \"tiny\"\nrecipe = 1"), "unknown key(s) recipe"),
])
def test_a_bad_declaration_fails_naming_what_is_wrong(runner, tmp_path, edit, message) -> None:
    path = _declare(tmp_path, GOOD.replace(*edit))
    with pytest.raises(runner.ExperimentError) as err:
        runner.load(path)
    assert message in str(err.value) and str(path) in str(err.value)
    res = subprocess.run([sys.executable, str(SCRIPT), str(path), "--dry-run"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and message in res.stderr


def test_the_dry_run_prints_the_commands_in_order(tmp_path: Path) -> None:
    runs, data = tmp_path / "runs", tmp_path / "data"
    cmd = [sys.executable, str(SCRIPT), str(ROOT / "experiments" / "fz23.toml"), "--dry-run",
           "--runs", str(runs), "--data", str(data), "--models", "models"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    lines = [line for line in res.stdout.splitlines() if not line.startswith("# ")]
    stage1, stage2, copy, calibrate, serve, *benchmark, stop = lines
    assert stage1.startswith("OMP_NUM_THREADS=1 vgiga train ")
    assert (f"--dataset {data}/mixed6" in stage1 and "--init-encoder models/vgiga-cvae/4"
            in stage1 and "--freeze-encoder" in stage1 and "--set latent_block=1" in stage1)
    assert f"--init {runs}/fz23/stage1/best" in stage2 and "--set" not in stage2
    assert copy == f"cp -r models {runs}/fz23/repo"
    assert calibrate == (f"vgiga calibrate {runs}/fz23/stage2/best --dataset {data}/mixed9 "
                         f"--out {runs}/fz23/repo/vgiga-cvae-fz23/1")
    assert serve.startswith(f"vgiga serve --models {runs}/fz23/repo ") and serve.endswith("&")
    assert [b.split()[1] for b in benchmark] == ["evaluate"] * 2 + ["diversity"] * 2
    assert "--model vgiga-cvae-fz23:1 --model vgiga-cvae:4" in benchmark[0]
    assert stop == "kill %1"
    assert not runs.exists()  # a dry run writes nothing


def test_a_tiny_declaration_trains_exports_and_a_rerun_continues(tmp_path: Path) -> None:
    data, runs, models = tmp_path / "data", tmp_path / "runs", tmp_path / "models"
    write_dataset(data / "tiny", scenes=3, seed=1, grasps_per_scene=4, occ_points=300)
    tiny = (GOOD.replace('"vgiga-cvae"', '"giga"').replace("latent_dim", "hidden")
            .replace('"mixed6"', '"tiny"').replace("lr = 5e-4", "lr = 1e-3\nepochs = 1\n"
            "batch_size = 1\ngrasps_per_item = 2\naugment = false\nselection = \"\"\n"
            "max_steps_per_epoch = 2") + '[ship]\nname = "giga"\nversion = 3\n')
    path = _declare(tmp_path, tiny)
    cmd = [sys.executable, str(SCRIPT), str(path), "--data", str(data), "--runs", str(runs),
           "--models", str(models)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    version = load_model_version(models / "giga" / "3")
    assert version.config["model_config"]["hidden"] == 16
    digest = version.digest
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "--resume" in again.stdout and "# skipped (the version exists)" in again.stdout
    assert load_model_version(models / "giga" / "3").digest == digest


def test_the_household_runs_fit_the_mesh_level_and_train_alike(tmp_path: Path) -> None:
    """The three hh1 declarations: one dataset, one budget, and the mesh level fitted on
    the fresh validation scenes (`[calibrate] occupancy`)."""
    runs, data = tmp_path / "runs", tmp_path / "data"
    trains = []
    for m in ("giga", "vgiga", "vgiga-cvae"):
        cmd = [sys.executable, str(SCRIPT), str(ROOT / "experiments" / f"hh1-{m}.toml"),
               "--dry-run", "--runs", str(runs), "--data", str(data), "--models",
               str(tmp_path / "models")]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert res.returncode == 0, res.stderr
        lines = [line for line in res.stdout.splitlines() if not line.startswith("# ")]
        train, calibrate = lines[0], lines[-1]  # (a copy of the repository between)
        if m == "vgiga-cvae":  # the shipped one calibrates into the repository
            assert f"--out {tmp_path}/models/vgiga-cvae/6 " in calibrate
        assert calibrate.endswith(f"--occupancy-dataset {data}/household-pile-val "
                                  f"--occupancy-dataset {data}/household-packed-val")
        trains.append(train.split(" --set")[0].replace(f"--model {m} ", "--model M ")
                      .replace(f"/hh1-{m}/", "/hh1-M/"))
    assert len(set(trains)) == 1, trains
