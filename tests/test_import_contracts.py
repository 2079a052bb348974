"""The import contracts of pyproject.toml ([tool.importlinter], the README's architecture)
hold for the tree, and `lint-imports` breaks on a copy of the tree that violates one."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")
# folder of each import package (the `where` entries of pyproject's packages.find)
PACKAGES = {"vgiga": ".", "vgiga_cli": "cli", "vgiga_client": "client",
            "vgiga_service": "service", "vgiga_sim": "sim_harness", "vgiga_proto": "proto"}


def _lint(cwd: Path, pythonpath: list[Path] | None = None) -> subprocess.CompletedProcess:
    env = None
    if pythonpath is not None:
        import os

        env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in pythonpath)}
    return subprocess.run([str(LINT), "--no-cache", "--no-logo"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def _copy_tree(dst: Path) -> list[Path]:
    """The import packages (.py files only) and pyproject.toml, laid out as in the repo;
    returns the folders to put on the path so these copies are imported, not the repo's."""
    shutil.copy(ROOT / "pyproject.toml", dst / "pyproject.toml")
    for package, folder in PACKAGES.items():
        shutil.copytree(ROOT / folder / package, dst / folder / package,
                        ignore=lambda d, names: [n for n in names if not (
                            n.endswith(".py") or (Path(d) / n).is_dir())
                            or n == "__pycache__"])
    return sorted({dst / folder for folder in PACKAGES.values()})


@pytest.mark.quick
def test_the_tree_keeps_every_contract() -> None:
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


@pytest.mark.parametrize(("module", "line", "refusal"), [
    # how the components registered their commands before the CLI had its own package
    ("sim_harness/vgiga_sim/commands.py", "from vgiga.cli import add_command",
     "vgiga_sim is not allowed to import vgiga"),
    ("client/vgiga_client/commands.py", "import torch",
     "vgiga_client is not allowed to import torch"),
    ("vgiga/models.py", "from vgiga_service import engine",
     "vgiga is not allowed to import vgiga_service"),
    ("vgiga/inference.py", "from vgiga_sim import world",
     "vgiga is not allowed to import vgiga_sim"),
    ("service/vgiga_service/app.py", "import vgiga_client",
     "vgiga_service is not allowed to import vgiga_client"),
    ("cli/vgiga_cli/app.py", "import vgiga.commands",
     "vgiga_cli is not allowed to import vgiga"),
])
def test_a_violation_breaks_its_contract(tmp_path: Path, module: str, line: str,
                                         refusal: str) -> None:
    path = _copy_tree(tmp_path)
    target = tmp_path / module
    # an import inside a function counts as much as one at the top
    target.write_text(target.read_text() + f"\n\ndef _violation() -> None:\n    {line}\n")
    r = _lint(tmp_path, path)
    assert r.returncode != 0, r.stdout
    assert f"{refusal}:" in r.stdout, r.stdout
