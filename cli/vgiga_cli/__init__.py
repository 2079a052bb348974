"""The `vgiga` command line: one program, one subcommand per job (`vgiga_cli.app`)."""

from vgiga_cli.app import main

__all__ = ["main"]
