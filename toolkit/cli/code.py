"""`touchgrasp code`: read and write semantic codes."""
from __future__ import annotations

import click

from touchgrasp.codes import INTENTIONS, PARTS, SemanticCode


@click.group("code")
def command() -> None:
    """Semantic codes: 16 touch bits + 4 intention bits."""


@command.command("explain")
@click.argument("code")
def explain(code: str) -> None:
    """Print the parts and intentions of CODE (text like 100,000,000,000,000,0|1000, or an int)."""
    c = SemanticCode.coerce(code)
    click.echo(f"text:       {c}")
    click.echo(f"int:        {int(c)}")
    click.echo(f"touch:      {', '.join(c.parts) or '(none)'}")
    click.echo(f"intentions: {', '.join(c.intentions) or '(none)'}")
    click.echo(c.explain())


@command.command("make")
@click.option("--part", "parts", multiple=True, type=click.Choice(PARTS), help="a touching part")
@click.option("--intention", "intentions", multiple=True, type=click.Choice(INTENTIONS))
def make(parts: tuple[str, ...], intentions: tuple[str, ...]) -> None:
    """Build a code from part and intention names; print its text and integer."""
    c = SemanticCode.from_parts(parts, intentions)
    click.echo(f"{c}\t{int(c)}")
