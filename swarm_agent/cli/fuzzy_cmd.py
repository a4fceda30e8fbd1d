"""``swarm fuzzy identify``: regenerate the shipped TS rule base."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Attach the ``fuzzy`` command group to ``app``."""
    fuzzy = typer.Typer(help="TS fuzzy rule base: identification.", no_args_is_help=True)
    app.add_typer(fuzzy, name="fuzzy")
