import argparse
import re
import subprocess
import sys

import pytest

from vgiga_cli import app as cli

# Every subcommand, in the order of `vgiga --help` (harness, model core, service, client),
# and the component whose handler runs it.
COMMANDS = {"scene": "vgiga_sim", "generate": "vgiga_sim", "balance": "vgiga_sim",
            "evaluate": "vgiga_sim", "diversity": "vgiga_sim", "demo": "vgiga_sim",
            "train": "vgiga", "export": "vgiga", "calibrate": "vgiga", "serve": "vgiga_service",
            "detect": "vgiga_client", "models": "vgiga_client"}


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _help_listing(help_text: str) -> list[str]:
    """The command names of the "subcommands:" section of `vgiga --help`, in order."""
    section = help_text.split("subcommands:\n", 1)[1]
    return re.findall(r"^    (\S+)", section, flags=re.MULTILINE)


@pytest.mark.quick
def test_every_component_registers_its_commands() -> None:
    """The entry points of every component give exactly these subcommands, in help
    order, each run by a handler of its own component."""
    parser = cli.build_parser()
    subs = _subcommands(parser)
    assert list(subs) == list(COMMANDS)
    assert _help_listing(parser.format_help()) == list(COMMANDS)
    for name, sub in subs.items():
        handler = sub.get_default("_handler")
        assert handler.split(".")[0] == COMMANDS[name], (name, handler)


@pytest.mark.quick
def test_the_installed_program_lists_the_same_commands() -> None:
    """`python -m vgiga_cli --help` (what the `vgiga` script runs) lists them too."""
    r = subprocess.run([sys.executable, "-m", "vgiga_cli", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert _help_listing(r.stdout) == list(COMMANDS)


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
            "from vgiga_cli import main; "
            f"sys.exit(main({argv!r}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 3, r.stderr
    assert f"[{extra}]" in r.stderr and f"pip install 'vgiga[{extra}]'" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.quick
def test_a_missing_component_package_drops_only_its_commands(monkeypatch) -> None:
    monkeypatch.setattr(cli, "command_sources", lambda: [
        ("gone", "vgiga_not_installed.commands:register"), ("core", "vgiga.commands:register")])
    assert list(_subcommands(cli.build_parser())) == ["train", "export", "calibrate"]


@pytest.mark.quick
def test_train_help_lists_the_model_config_keys_from_the_config_classes() -> None:
    """`vgiga train --help` lists every key `--set` takes, generated from the dataclass
    fields of each model's config class, with each model's default."""
    import dataclasses
    import json

    from vgiga.config import MODEL_CONFIGS

    text = _subcommands(cli.build_parser())["train"].format_help()
    listing = text.split("model config keys (--set KEY=VALUE)", 1)[1]
    shown = dict(re.findall(r"^  (\w+) \(.*?\) = (.*?): ", listing, flags=re.MULTILINE))
    keys = list(dict.fromkeys(f.name for cls in MODEL_CONFIGS.values()
                              for f in dataclasses.fields(cls) if f.name != "name"))
    assert list(shown) == keys
    for key, text in shown.items():
        if " (" in text:  # "DEFAULT (MODEL, ...); DEFAULT (MODEL, ...)"
            defaults = {m: value for part in text.split("; ")
                        for value, models in [re.fullmatch(r"(.*) \((.*)\)", part).groups()]
                        for m in models.split(", ")}
        else:  # one default, every model
            defaults = dict.fromkeys(MODEL_CONFIGS, text)
        assert defaults == {m: json.dumps(f.default) for m, cls in MODEL_CONFIGS.items()
                            for f in dataclasses.fields(cls) if f.name == key}, key


@pytest.mark.quick
def test_set_refuses_a_key_the_model_does_not_have(tmp_path, capsys) -> None:
    argv = ["train", "--dataset", str(tmp_path / "none"), "--model", "giga",
            "--out", str(tmp_path / "run"), "--set", "latent_dim=16"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "GigaConfig: unknown key(s) ['latent_dim']" in err
    assert not (tmp_path / "run").exists()
