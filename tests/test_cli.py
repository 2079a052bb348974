import subprocess
import sys

from vgiga import cli


def test_every_component_registers_its_commands() -> None:
    help_text = cli.build_parser().format_help()
    for cmd in ("scene", "generate", "balance", "evaluate", "diversity", "demo", "train",
                "export", "serve", "detect", "models"):
        assert cmd in help_text


def test_missing_extra_names_the_extra(tmp_path) -> None:
    """With pybullet hidden, `vgiga scene` says which extra to install (exit 3)."""
    blocker = tmp_path / "pybullet.py"
    blocker.write_text("raise ModuleNotFoundError(\"No module named 'pybullet'\", "
                       "name='pybullet')\n")
    code = (f"import sys; sys.path.insert(0, {str(tmp_path)!r}); "
            "from vgiga.cli import main; "
            f"sys.exit(main(['scene', '--out', {str(tmp_path / 's')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 3, r.stderr
    assert "[sim]" in r.stderr and "pip install 'vgiga[sim]'" in r.stderr


def test_a_missing_component_package_drops_only_its_commands(monkeypatch) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("vgiga_not_installed.commands",
                                                 "vgiga.commands"))
    help_text = cli.build_parser().format_help()
    assert "train" in help_text and "serve" not in help_text
