"""`maru protocol`: decode captures and build packets by hand."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    sub = typer.Typer(help="Decode raw cradle captures and build packets by hand.", no_args_is_help=True)
    app.add_typer(sub, name="protocol")
