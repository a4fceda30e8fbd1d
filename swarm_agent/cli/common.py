"""Helpers shared by the process entry points (agent, world-sim, shape server, launcher)."""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path
from typing import Any, NoReturn

from swarm_agent.config_io import load_config_file, merge_options

__all__ = ["fail", "options", "parse_ids", "run_app", "setup_logging", "watch_parent"]


def fail(prog: str, message: str, *, code: int = 2) -> NoReturn:
    """Print one error line on stderr and exit (2: bad input, 1: runtime failure)."""
    import typer  # here, not at import: the agent's entry point does not load typer
    from rich.console import Console  # nor rich

    Console(stderr=True, highlight=False, soft_wrap=True).print(
        f"{prog}: error: {message}", markup=False)
    raise typer.Exit(code=code)


def run_app(prog: str, app: Any) -> None:
    """Run a typer ``app``; a missing optional extra is one error line and exit 2."""
    from swarm_agent.extras import MissingExtraError

    try:
        app()
    except MissingExtraError as exc:
        import sys

        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def setup_logging(verbose: bool) -> None:
    """Log to stderr: INFO with ``--verbose``, WARNING otherwise."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


def parse_ids(text: str) -> tuple[int, ...]:
    """Parse ``"2,4"`` into ``(2, 4)``.

    Raises
    ------
    ValueError
        If an item is not a non-negative integer.
    """
    try:
        ids = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise ValueError(f"expected comma-separated robot ids such as 2,4; got {text!r}") from None
    if any(i < 0 for i in ids):
        raise ValueError(f"robot ids must be >= 0; got {text!r}")
    return ids


def options(config: Path | None, flags: dict[str, Any], *, allowed: set[str]) -> dict[str, Any]:
    """Merge a config file (``controller`` and ``robot`` tables allowed too) with flags."""
    return merge_options(load_config_file(config), flags,
                         allowed=allowed | {"controller", "robot"})


def watch_parent(pid: int | None, stop: threading.Event) -> None:
    """Set ``stop`` once this process's parent is no longer ``pid`` (the launcher died).

    A daemon thread polls ``os.getppid()`` every 0.5 s; nothing happens for None.
    """
    if pid is None:
        return

    def poll() -> None:
        while not stop.wait(0.5):
            if os.getppid() != pid:
                logging.getLogger(__name__).warning("parent %d is gone; stopping", pid)
                stop.set()

    threading.Thread(target=poll, name="parent-watch", daemon=True).start()
