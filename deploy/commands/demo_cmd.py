"""`maru demo`: the full stack on simulated robots (lands with the live stack)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo() -> None:
        """Run 7 simulated robots through a short continuous session (not built yet)."""
        typer.echo(
            "maru demo is not built yet: it will run the full stack (simulated driver, pose "
            "server, 7 agents) through a short continuous session. Until then try `maru eval`.",
            err=True,
        )
        raise typer.Exit(code=2)
