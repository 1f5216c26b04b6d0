"""`maru eval`: batch evaluation of a navigation method on instance sets."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    return None
