"""``swarm sweep SPEC``: a grid of in-process runs on dask.distributed (docs/sweeps.md)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from swarm_agent.entrypoint import fail

__all__ = ["register"]

_ADDRESS = re.compile(r"^(tcp|tls|inproc|ws|wss|ucx)://\S+$")


def register(app: typer.Typer) -> None:
    """Attach ``sweep`` to ``app``."""

    @app.command("sweep")
    def sweep(
        spec: Annotated[Path, typer.Argument(help="Sweep spec, a .toml or .yaml file.")],
        out: Annotated[Path | None, typer.Option(
            help="Sweep directory [default: runs/sweep-<spec name>]; re-running resumes.")] = None,
        scheduler: Annotated[str | None, typer.Option(
            help="A running dask scheduler, e.g. tcp://HOST:8786 [default: a local cluster].")
        ] = None,
        workers: Annotated[int | None, typer.Option(
            help="Worker processes of the local cluster [default: all cores].")] = None,
        quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
        no_plots: Annotated[bool, typer.Option("--no-plots", help="Skip the box plots.")] = False,
        dry_run: Annotated[bool, typer.Option(
            "--dry-run", help="Check the spec and print the number of cells; run nothing.")] = False,
    ) -> None:
        """Run scenario x team size x controller x params x seeds; one row per run."""
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        from world_sim.sweep import load_spec, run_sweep


        try:
            sw = load_spec(spec)
        except ValueError as exc:
            fail("swarm sweep", str(exc))
        if scheduler is not None and not _ADDRESS.match(scheduler):
            fail("swarm sweep", f"--scheduler must be an address like tcp://HOST:8786, got {scheduler!r}")
        if scheduler is not None and workers is not None:
            fail("swarm sweep", "--workers sizes the local cluster; it cannot be used with --scheduler")
        if workers is not None and not 1 <= workers <= 512:
            fail("swarm sweep", f"--workers must be in [1, 512], got {workers}")
        target = out if out is not None else Path("runs") / f"sweep-{sw.name}"
        console = Console(stderr=True)
        if dry_run:
            typer.echo(f"{len(sw.cells)} cells: " + ", ".join(f"{k} {len(v) or 'preset'}"
                                                            for k, v in sw.axes.items()))
            return
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            fail("swarm sweep", "needs dask.distributed: pip install 'nsb-swarm[sweep]'")
        if target.exists() and not target.is_dir():
            fail("swarm sweep", f"--out {target} is not a directory")
        columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn(),
                   TimeRemainingColumn())
        with Progress(*columns, console=console, disable=quiet, transient=True) as bar:
            task = bar.add_task(f"sweep {sw.name}", total=len(sw.cells), failed=0)
            failed = 0

            def tick(done: int, total: int, row: dict) -> None:
                nonlocal failed
                failed += row.get("status") != "ok"
                bar.update(task, completed=done, failed=failed)

            try:
                report = run_sweep(sw, target, scheduler=scheduler, workers=workers,
                                   progress=tick, plots=not no_plots)
            except OSError as exc:
                fail("swarm sweep", f"{target}: {exc.strerror or exc}", code=1)
            except (TimeoutError, ConnectionError) as exc:
                fail("swarm sweep", f"cannot reach the scheduler {scheduler}: {exc}", code=1)
        typer.echo(f"{report.total} cells: {report.ran} run now ({report.failed} failed), "
                   f"{report.skipped} finished before; table {report.table}")
        if report.failed:
            raise typer.Exit(code=1)
