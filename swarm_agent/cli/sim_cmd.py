"""``swarm sim`` and ``swarm report`` (placeholder, filled in next)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Attach ``sim`` and ``report`` to ``app``."""
