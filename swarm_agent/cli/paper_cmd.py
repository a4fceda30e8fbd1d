"""``swarm paper``: every figure and table of the paper and of docs/results.md.

A thin entry point: it checks its arguments and calls :func:`world_sim.paper.generate`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from swarm_agent.entrypoint import fail


def _writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        fail("swarm paper", f"--out {out} is not a writable directory ({exc.strerror or exc})")


def register(app: typer.Typer) -> None:
    """Attach ``paper`` to ``app``."""

    @app.command("paper", short_help="Regenerate the paper's figures 4-13 and Table 1.")
    def paper(
        out: Annotated[Path, typer.Option(help="Output directory (figures/, runs/, tables.md).")],
        jobs: Annotated[int, typer.Option(
            help="Worker processes (the figures do not depend on it).")] = 1,
        quiet: Annotated[bool, typer.Option("--quiet", help="No progress lines.")] = False,
    ) -> None:
        """Regenerate Figs. 4-13, Table 1 and the ablation tables (docs/results.md)."""
        from world_sim.paper import RUNS, generate

        cpus = os.cpu_count() or 1
        if not 1 <= jobs <= max(cpus, 1) * 4:
            fail("swarm paper", f"--jobs must be an integer in [1, {max(cpus, 1) * 4}]; got {jobs}")
        _writable(out)
        console = Console(stderr=True, highlight=False)

        def tick(done: int, total: int, key: str, seconds: float) -> None:
            if not quiet:
                console.print(f"[{done}/{total}] {key} ({seconds:.0f} s)", markup=False)

        if not quiet:
            console.print(f"swarm paper: {len(RUNS)} runs into {out} with {jobs} job(s)",
                          markup=False)
        result = generate(out, jobs=jobs, progress=tick)
        typer.echo(f"wrote {len(result['figures'])} figures and {len(result['tables'])} tables "
                   f"to {out} (tables.md)")
