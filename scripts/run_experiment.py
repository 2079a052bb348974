"""Run a declared experiment: `experiments/<run>.toml` -> train, calibrate, benchmark.

    python scripts/run_experiment.py experiments/fz23.toml [more.toml ...]
        [--data ../vgiga-data] [--runs ../vgiga-runs] [--models models] [--dry-run]

A declaration names a model, its shapes and its training stages; the runner turns it into
the `vgiga` commands it would type by hand and runs them in order (`--dry-run` prints
them). The layout of one run, RUN = the file's stem:

- stage S trains into RUNS/RUN/S (`vgiga train`; a stage whose folder already holds a run
  is continued with `--resume`, which is a no-op once it has all its epochs);
- the last stage's best epoch becomes a model version: calibrated (`vgiga calibrate`,
  when the declaration has [calibrate]) or exported (`vgiga export`), into
  MODELS/NAME/VERSION when the declaration has [ship], else into RUNS/RUN/repo, a copy of
  MODELS, as `<model>-RUN` version 1 (a version is written once: an existing one is kept);
- [evaluate] and [diversity] serve that repository on loopback and run `vgiga evaluate` /
  `vgiga diversity` into RUNS/RUN/eval-KIND and RUNS/RUN/div-KIND, on the blocks object
  sets unless the table's `objects` names another.

The keys (see experiments/README.md for the runs): top level `summary`, `model`, `set`
(ModelConfig overrides, as `vgiga train --set`), `outputs` (where the outputs of the run
were kept), `stage` (a list), `calibrate` (`dataset`: the training data, whose validation
split fits the quality; `occupancy`: fresh validation datasets for the mesh level),
`ship`, `evaluate`, `diversity`. Paths may use
{models}, {runs} and {data}; a stage's `init` may name an earlier stage.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
import tomllib
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

TOP_KEYS = {"summary", "model", "set", "outputs", "stage", "calibrate", "ship", "evaluate",
            "diversity"}
# stage key -> (type, default); each becomes the `vgiga train` flag of the same name
STAGE_KEYS: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "name": (str, None), "dataset": (str, None), "epochs": (int, 8), "lr": ((int, float), None),
    "seed": (int, 0), "batch_size": (int, 2), "grasps_per_item": (int, 32),
    "selection": (str, "balanced"), "augment": (bool, True), "init": (str, None),
    "init_encoder": (str, None), "freeze_encoder": (bool, False), "teacher": (str, None),
    "threads": (int, None), "max_steps_per_epoch": (int, None), "occ_points": (int, None),
}
REQUIRED = {"name", "dataset", "lr"}
CALIBRATE_KEYS = {"dataset", "occupancy"}
SHIP_KEYS = {"name", "version"}
EVALUATE_KEYS = {"scenes", "objects", "rounds", "seeds", "compare", "min_quality", "workers"}
DIVERSITY_KEYS = {"scenes", "objects", "compare", "min_quality", "temperatures", "test_scenes"}
# Every declared run was measured on the procedural test sets, which `vgiga evaluate` names
# "blocks" since the household sets became its default (docs/objects.md).
DEFAULT_EVAL_OBJECTS = "blocks"
SCENE_KINDS = {"pile", "packed"}


class ExperimentError(ValueError):
    """A declaration that cannot be run; the message names the file and the key."""


@dataclass
class Step:
    """One command of a plan. kind: "run" (argv, waits), "copy" (argv[0] -> argv[1]),
    "serve" (argv in the background until the next "stop"), "stop"."""

    kind: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    skip: str = ""  # why the step is not needed (its output exists), "" = run it

    def shell(self) -> str:
        env = " ".join(f"{k}={v}" for k, v in self.env.items())
        line = {"copy": lambda: f"cp -r {shlex.quote(self.argv[0])} {shlex.quote(self.argv[1])}",
                "serve": lambda: shlex.join(self.argv) + " &",
                "stop": lambda: "kill %1"}.get(self.kind, lambda: shlex.join(self.argv))()
        line = f"{env} {line}" if env else line
        return f"# skipped ({self.skip}): {line}" if self.skip else line


def _check(cond: bool, path: Path, msg: str) -> None:
    if not cond:
        raise ExperimentError(f"{path}: {msg}")


def _check_keys(table: Any, allowed: set[str], path: Path, where: str) -> None:
    _check(isinstance(table, dict), path, f"{where} must be a table")
    unknown = sorted(set(table) - allowed)
    _check(not unknown, path, f"{where}: unknown key(s) {', '.join(unknown)} "
           f"(known: {', '.join(sorted(allowed))})")


def _check_model(model: Any, overrides: dict[str, Any], path: Path) -> None:
    """The model is registered and `set` is a valid config of it (as `vgiga train` checks)."""
    from vgiga.config import ConfigError, ModelConfig, from_dict, to_dict
    from vgiga.models import default_config, known_models

    _check(model in known_models(), path,
           f"model {model!r} is not registered (known: {', '.join(known_models())})")
    try:
        from_dict(ModelConfig, {**to_dict(default_config(model)), **overrides}).validate()
    except ConfigError as exc:
        raise ExperimentError(f"{path}: set: {exc}") from exc


def load(path: Path) -> dict[str, Any]:
    """Read and check one declaration; returns it with the stage defaults filled in."""
    try:
        exp = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{path}: not valid TOML: {exc}") from exc
    _check_keys(exp, TOP_KEYS, path, "the declaration")
    for key in ("summary", "model"):
        _check(isinstance(exp.get(key), str) and exp[key], path, f"{key!r} must be a string")
    _check(isinstance(exp.setdefault("set", {}), dict), path, "set must be a table")
    _check_model(exp["model"], exp["set"], path)
    stages = exp.get("stage")
    _check(isinstance(stages, list) and stages, path, "needs at least one [[stage]]")
    names: list[str] = []
    for i, stage in enumerate(stages):
        where = f"stage {i + 1}"
        _check_keys(stage, set(STAGE_KEYS), path, where)
        for key, (typ, default) in STAGE_KEYS.items():
            if key not in stage:
                _check(key not in REQUIRED, path, f"{where}: {key!r} is required")
                stage[key] = default
            elif not isinstance(stage[key], typ) or (typ is int and isinstance(stage[key], bool)):
                raise ExperimentError(f"{path}: {where}: {key!r} has the wrong type "
                                      f"({type(stage[key]).__name__})")
        _check(stage["name"] not in names, path, f"{where}: name {stage['name']!r} repeats")
        _check(not (stage["init"] and stage["init_encoder"]), path,
               f"{where}: init and init_encoder exclude each other")
        if stage["init"] and "/" not in stage["init"] and "{" not in stage["init"]:
            _check(stage["init"] in names, path,
                   f"{where}: init {stage['init']!r} is no earlier stage")
        names.append(stage["name"])
    if "calibrate" in exp:
        _check_keys(exp["calibrate"], CALIBRATE_KEYS, path, "calibrate")
        _check(isinstance(exp["calibrate"].get("dataset"), str), path,
               "calibrate: 'dataset' is required")
        occ = exp["calibrate"].get("occupancy", [])
        _check(isinstance(occ, list) and all(isinstance(d, str) for d in occ), path,
               "calibrate: 'occupancy' must be a list of dataset names (fresh validation "
               "scenes for the mesh level)")
    if "ship" in exp:
        _check_keys(exp["ship"], SHIP_KEYS, path, "ship")
        ship = exp["ship"]
        _check(isinstance(ship.get("name"), str) and isinstance(ship.get("version"), int)
               and not isinstance(ship.get("version"), bool) and ship["version"] >= 1, path,
               "ship needs a 'name' and a positive integer 'version'")
    for table, keys in (("evaluate", EVALUATE_KEYS), ("diversity", DIVERSITY_KEYS)):
        if table in exp:
            _check_keys(exp[table], keys, path, table)
            kinds = exp[table].get("scenes", ["pile", "packed"])
            _check(isinstance(kinds, list) and kinds and set(kinds) <= SCENE_KINDS, path,
                   f"{table}: scenes must be a list of pile / packed")
    return exp


def datasets(exp: dict[str, Any]) -> set[str]:
    """Every dataset a declaration reads (names of folders under --data)."""
    out = {s["dataset"] for s in exp["stage"]}
    if "calibrate" in exp:
        out.add(exp["calibrate"]["dataset"])
        out.update(exp["calibrate"].get("occupancy", []))
    return out


def vgiga_command() -> list[str]:
    """The `vgiga` program of this interpreter's environment, else the one on PATH."""
    beside = Path(sys.executable).parent / "vgiga"
    return [str(beside)] if beside.is_file() else ["vgiga"]


def plan(path: Path, exp: dict[str, Any], data: Path, runs: Path, models: Path,
         port: int = 8895) -> list[Step]:
    """The steps of one declaration, given what already exists on disk. Commands start
    with "vgiga", which `execute` resolves with `vgiga_command`."""
    vg = ["vgiga"]
    run = path.stem
    base = runs / run

    def expand(value: str) -> str:
        return value.format(models=models, runs=runs, data=data)

    steps: list[Step] = []
    for stage in exp["stage"]:
        out = base / stage["name"]
        argv = [*vg, "train", "--dataset", str(data / stage["dataset"]), "--model",
                exp["model"], "--out", str(out),
                "--epochs", str(stage["epochs"]), "--batch-size", str(stage["batch_size"]),
                "--grasps-per-item", str(stage["grasps_per_item"]), "--lr", str(stage["lr"]),
                "--seed", str(stage["seed"])]
        if stage["selection"]:  # "" = every grasp point of the dataset
            argv += ["--selection", stage["selection"]]
        if stage["augment"]:
            argv.append("--augment")
        if stage["max_steps_per_epoch"]:
            argv += ["--max-steps-per-epoch", str(stage["max_steps_per_epoch"])]
        if stage["occ_points"]:
            argv += ["--occ-points", str(stage["occ_points"])]
        init = stage["init"]
        if init:  # an earlier stage's best epoch, or a model version directory
            is_stage = init in {s["name"] for s in exp["stage"]}
            argv += ["--init", str(base / init / "best") if is_stage else expand(init)]
        else:  # the shapes; with --init they come from the init's config
            for key, value in exp["set"].items():
                argv += ["--set", f"{key}={json.dumps(value)}"]
        for key in ("init_encoder", "teacher"):
            if stage[key]:
                argv += [f"--{key.replace('_', '-')}", expand(stage[key])]
        if stage["freeze_encoder"]:
            argv.append("--freeze-encoder")
        if (out / "train_config.json").is_file():
            argv.append("--resume")
        env = {"OMP_NUM_THREADS": str(stage["threads"])} if stage["threads"] else {}
        steps.append(Step("run", argv, env))

    last = base / exp["stage"][-1]["name"]
    if "ship" in exp:
        repo, name, version = models, exp["ship"]["name"], exp["ship"]["version"]
    else:
        repo, name, version = base / "repo", f"{exp['model']}-{run}", 1
        steps.append(Step("copy", [str(models), str(repo)],
                          skip="the repository exists" if repo.exists() else ""))
    target = repo / name / str(version)
    done = "the version exists" if target.exists() else ""
    if "calibrate" in exp:
        occ = [a for d in exp["calibrate"].get("occupancy", [])
               for a in ("--occupancy-dataset", str(data / d))]
        steps.append(Step("run", [*vg, "calibrate", str(last / "best"), "--dataset",
                                  str(data / exp["calibrate"]["dataset"]), "--out", str(target),
                                  *occ], skip=done))
    else:
        steps.append(Step("run", [*vg, "export", str(last), "--repo", str(repo), "--name", name,
                                  "--version", str(version)], skip=done))

    if "evaluate" in exp or "diversity" in exp:
        server = f"http://127.0.0.1:{port}"
        steps.append(Step("serve", [*vg, "serve", "--models", str(repo), "--host", "127.0.0.1",
                                    "--http-port", str(port), "--grpc-port", str(port + 1)]))
        for table, command in (("evaluate", "evaluate"), ("diversity", "diversity")):
            if table not in exp:
                continue
            cfg = exp[table]
            served = [f"{name}:{version}", *cfg.get("compare", [])]
            for kind in cfg.get("scenes", ["pile", "packed"]):
                argv = [*vg, command, "--server", server, "--scene", kind,
                        "--objects", str(cfg.get("objects", DEFAULT_EVAL_OBJECTS))]
                for m in served:
                    argv += ["--model", m]
                if table == "evaluate":
                    argv += ["--rounds", str(cfg.get("rounds", 20)), "--seeds",
                             *map(str, cfg.get("seeds", [0, 1, 2, 3, 4])),
                             "--workers", str(cfg.get("workers", 2)),
                             "--out", str(base / f"eval-{kind}")]
                else:
                    argv += ["--scenes", str(cfg.get("test_scenes", 4)),
                             "--out", str(base / f"div-{kind}")]
                    if "temperatures" in cfg:
                        argv += ["--temperatures", *map(str, cfg["temperatures"])]
                if "min_quality" in cfg:
                    argv += ["--min-quality", str(cfg["min_quality"])]
                steps.append(Step("run", argv))
        steps.append(Step("stop", []))
    return steps


def _wait_ready(url: str, proc: subprocess.Popen, timeout: float = 300.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with {proc.returncode} before it was ready")
        try:
            with urllib.request.urlopen(f"{url}/readyz", timeout=2.0) as reply:
                if reply.status == 200:
                    return
        except OSError:
            pass
        time.sleep(1.0)
    raise RuntimeError(f"the server at {url} was not ready after {timeout:g} s")


def execute(steps: list[Step]) -> None:
    """Run the steps in order; stops at the first failing command (rerun to continue)."""
    server: subprocess.Popen | None = None
    try:
        for step in steps:
            print(step.shell(), flush=True)
            if step.skip:
                continue
            env = {**os.environ, **step.env}
            argv = [*vgiga_command(), *step.argv[1:]] if step.argv[:1] == ["vgiga"] else step.argv
            if step.kind == "copy":
                shutil.copytree(step.argv[0], step.argv[1])
            elif step.kind == "serve":
                server = subprocess.Popen(argv, env=env)
                port = step.argv[step.argv.index("--http-port") + 1]
                _wait_ready(f"http://127.0.0.1:{port}", server)
            elif step.kind == "stop" and server is not None:
                server.terminate()
                server.wait(timeout=60)
                server = None
            elif step.kind == "run":
                subprocess.run(argv, env=env, check=True)
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=60)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("experiments", nargs="+", type=Path, help="declarations (.toml)")
    ap.add_argument("--data", type=Path, default=Path("../vgiga-data"),
                    help="folder of the datasets the declarations name")
    ap.add_argument("--runs", type=Path, default=Path("../vgiga-runs"),
                    help="folder of the runs (RUNS/<run>/...)")
    ap.add_argument("--models", type=Path, default=Path("models"),
                    help="the model repository ({models}; [ship] writes into it)")
    ap.add_argument("--port", type=int, default=8895, help="HTTP port of the benchmark server")
    ap.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = ap.parse_args(argv)
    try:
        loaded = [(p, load(p)) for p in args.experiments]
    except (ExperimentError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for path, exp in loaded:
        steps = plan(path, exp, args.data, args.runs, args.models, args.port)
        if args.dry_run:
            print(f"# {path}: {exp['summary']}")
            print("\n".join(s.shell() for s in steps))
        else:
            try:
                execute(steps)
            except (subprocess.CalledProcessError, RuntimeError) as exc:
                print(f"error: {path}: {exc}; rerun the same command to continue",
                      file=sys.stderr)
                return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
