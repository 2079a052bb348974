import subprocess
import sys

import pytest

from vgiga import cli


def test_every_component_registers_its_commands() -> None:
    help_text = cli.build_parser().format_help()
    for cmd in ("scene", "generate", "balance", "evaluate", "diversity", "demo", "train",
                "export", "serve", "detect", "models"):
        assert cmd in help_text


@pytest.mark.parametrize(("blocked", "argv", "extra"), [
    ("pybullet", ["scene", "--out", "{tmp}/s"], "sim"),
    # these import their heavy modules inside the handler, not at module level
    ("torch", ["serve", "--models", "{tmp}/none"], "service"),
    ("pybullet", ["evaluate", "--server", "http://127.0.0.1:9", "--out", "{tmp}/e"], "sim"),
    ("pybullet", ["demo", "--out", "{tmp}/d"], "sim"),
])
def test_missing_extra_names_the_extra(tmp_path, blocked: str, argv: list[str],
                                       extra: str) -> None:
    """With a module of an extra hidden, the subcommand says which extra to install
    (exit 3) instead of a traceback."""
    blocker = tmp_path / f"{blocked}.py"
    blocker.write_text(f"raise ModuleNotFoundError(\"No module named '{blocked}'\", "
                       f"name='{blocked}')\n")
    argv = [a.format(tmp=tmp_path) for a in argv]
    code = (f"import sys; sys.path.insert(0, {str(tmp_path)!r}); "
            "from vgiga.cli import main; "
            f"sys.exit(main({argv!r}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 3, r.stderr
    assert f"[{extra}]" in r.stderr and f"pip install 'vgiga[{extra}]'" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_missing_component_package_drops_only_its_commands(monkeypatch) -> None:
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("vgiga_not_installed.commands",
                                                 "vgiga.commands"))
    help_text = cli.build_parser().format_help()
    assert "train" in help_text and "serve" not in help_text
