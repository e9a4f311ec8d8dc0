"""The `touchgrasp` command: a thin click group; each subcommand lives in its own module here.

A subcommand module defines one click command or group named ``command``. Add its module name
to COMMAND_MODULES; the CLI stays thin: parse, call the library, print.
User errors (TouchgraspError) print one line on stderr and exit with status 2, no traceback.
"""
from __future__ import annotations

import importlib
import sys

import click

from touchgrasp.errors import TouchgraspError

COMMAND_MODULES = [
    "code",
    "dataset",
    "annotate",
    "objects",
    "demo",
    "export_usd",
    "review",
    "train", "eval_model", "predict",
    "evaluate", "rehearse",
    "hand",
    "synthesize",
]


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except TouchgraspError as e:
            # the library's hint names both spellings; on the command line only the flag applies
            click.secho(f"error: {e}".replace("pass overwrite=True (CLI: --force)", "pass --force"), fg="red", err=True)
            sys.exit(2)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="touchgrasp")
def cli() -> None:
    """touchgrasp: functional grasps for the Shadow Hand from semantic touch codes."""


for _name in COMMAND_MODULES:
    try:
        _mod = importlib.import_module(f"touchgrasp.cli.{_name}")
    except ModuleNotFoundError as _e:
        # Only a subcommand module not written yet is skipped; a missing dependency inside an
        # existing module is a real error and must surface.
        if _e.name != f"touchgrasp.cli.{_name}":
            raise
        continue
    cli.add_command(_mod.command)


def main() -> None:
    cli(prog_name="touchgrasp")
