"""The `vgiga` program: it finds the subcommands, runs the one asked for, and turns a
missing extra, Ctrl-C and SIGTERM into a clear message and exit status.

Each component declares a light `commands` module (argparse only, no heavy imports) as
an entry point of the group `vgiga.commands` in pyproject.toml. Its `register(add)`
calls `add(name, handler="module:function", extra=..., help=...)` once per subcommand
and fills in the returned parser's arguments; the component imports nothing from this
package. The handler is imported only when its subcommand runs, so `vgiga --help` and the
client subcommands work on a client-only install, and a subcommand whose extra is
missing says which extra to install instead of printing a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from functools import partial
from importlib.metadata import entry_points

GROUP = "vgiga.commands"
# Entry-point names in the order of `vgiga --help`; others follow in name order.
HELP_ORDER = ("sim", "core", "service", "client")

# Third-party top-level modules that each extra brings.
EXTRA_MODULES = {
    "core": {"torch", "safetensors", "scipy", "skimage", "tqdm", "matplotlib"},
    "service": {"fastapi", "uvicorn", "pydantic", "grpc_health", "grpc_reflection",
                "prometheus_client", "torch", "safetensors", "scipy", "skimage"},
    "sim": {"pybullet", "pybullet_data", "open3d", "scipy", "trimesh", "tqdm", "matplotlib"},
    "ray": {"ray"},
}


class MissingExtraError(RuntimeError):
    """A subcommand needs an optional dependency group that is not installed."""


def add_command(
    sub: argparse._SubParsersAction,
    name: str,
    *,
    handler: str,
    extra: str | None,
    help: str,
    description: str | None = None,
) -> argparse.ArgumentParser:
    """Add a subcommand whose implementation is `handler` ("module:function"); a
    component's `register` gets this with `sub` bound."""
    parser = sub.add_parser(
        name,
        help=help,
        description=description or help,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.set_defaults(_handler=handler, _extra=extra, _command=name)
    return parser


def command_sources() -> list[tuple[str, str]]:
    """(entry-point name, "module:register") of every installed component, in help order."""
    found = {ep.name: ep.value for ep in entry_points(group=GROUP)}
    rank = {name: i for i, name in enumerate(HELP_ORDER)}
    return sorted(found.items(), key=lambda item: (rank.get(item[0], len(rank)), item[0]))


def _missing_extra(exc: ModuleNotFoundError, extra: str | None,
                   command: str) -> MissingExtraError | None:
    """The error to show for a missing third-party module that an extra brings (the
    subcommand's own extra first, then any other, e.g. `demo` also needs [service]);
    None for any other missing module (a bug: re-raised)."""
    missing = (exc.name or "").split(".")[0]
    order = ([extra] if extra is not None else []) + [e for e in EXTRA_MODULES if e != extra]
    for name in order:
        if missing in EXTRA_MODULES[name]:
            return MissingExtraError(
                f"`vgiga {command}` needs the [{name}] extra (missing module {missing!r}). "
                f"Install it with: pip install 'vgiga[{name}]'")
    return None


def _load_handler(handler: str, extra: str | None, command: str) -> Callable[..., int | None]:
    module_name, func_name = handler.split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        err = _missing_extra(exc, extra, command)
        if err is not None:
            raise err from exc
        raise
    return getattr(module, func_name)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vgiga",
        description="Variational GIGA: grasp inference service, simulator, training, benchmark.",
    )
    sub = parser.add_subparsers(title="subcommands", metavar="COMMAND")
    for _, target in command_sources():
        module_name, func_name = target.split(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name in (module_name, module_name.split(".")[0]):
                continue  # that component is not installed
            raise
        getattr(module, func_name)(partial(add_command, sub))
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be, so that both stop a job the same way."""


def _terminated(signum: int, frame: object) -> None:
    raise Terminated


_RESUME_HINTS = {
    "generate": "rerun the same command with --resume to continue",
    "train": "rerun with --resume to continue from the last finished epoch",
    "evaluate": "rerun the same command to continue",
    "diversity": "rerun the same command to continue",
}


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "_handler"):
        parser.print_help()
        return 2
    try:
        func = _load_handler(args._handler, args._extra, args._command)
    except MissingExtraError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    if threading.current_thread() is threading.main_thread():
        # Containers, schedulers and `kill` stop a job with SIGTERM, not Ctrl-C: give it
        # the same clean stop (workers ended, files complete, locks released). `vgiga
        # serve` installs its own handler (the drain) once its event loop runs.
        signal.signal(signal.SIGTERM, _terminated)
    try:
        code = func(args)
    except ModuleNotFoundError as exc:  # handlers import their heavy modules lazily too
        err = _missing_extra(exc, args._extra, args._command)
        if err is None:
            raise
        print(f"error: {err}", file=sys.stderr)
        return 3
    except KeyboardInterrupt as exc:
        how, code = ("terminated", 143) if isinstance(exc, Terminated) else ("interrupted", 130)
        hint = _RESUME_HINTS.get(args._command)
        print(how + (f"; finished work is kept: {hint}" if hint else ""), file=sys.stderr)
        return code
    except BrokenPipeError:  # `vgiga models | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush is quiet
        return 1
    return int(code or 0)
