"""``swarm record``, ``swarm export --mcap`` and ``swarm replay`` (see docs/console.md)."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["register"]

_DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
_Connect = Annotated[str, typer.Option(help="Router endpoint.")]


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def register(app: typer.Typer) -> None:
    """Attach ``record``, ``export`` and ``replay`` to ``app``."""
    from .common import fail

    @app.command("record")
    def record(
        out: Annotated[Path, typer.Option(help="MCAP file to write.")],
        team: Annotated[str, typer.Option(help="Team namespace.")] = "run",
        connect: _Connect = _DEFAULT_CONNECT,
        duration: Annotated[float | None, typer.Option(help="Stop after this long, s.")] = None,
        until_final: Annotated[bool, typer.Option(
            "--until-final", help="Stop after the world-sim's final tick.")] = False,
    ) -> None:
        """Record a team's traffic to MCAP (raw messages plus Foxglove channels).

        Ends on Ctrl-C or SIGTERM, after --duration, or with --until-final.
        """
        from swarm_agent.bus import keys
        from swarm_agent.record import record_team

        if duration is not None and not 0.0 < duration <= 1e6:
            fail("swarm record", f"--duration must be in (0, 1e6], got {duration}")
        if out.suffix != ".mcap":
            fail("swarm record", f"--out must end in .mcap, got {out}")
        try:
            keys.validate_team(team)
            counts = record_team(connect, team, out, stop=_stop_on_signals(),
                                 duration_s=duration, until_final=until_final,
                                 ready=lambda: typer.echo(f"recording swarm/{team}/** to {out}"))
        except (RuntimeError, ValueError, OSError) as exc:
            fail("swarm record", str(exc), code=1)
        from swarm_agent.record.mcap_io import dropped_of_recording

        raw = sum(v for k, v in counts.items() if k.startswith("swarm/"))
        dropped = dropped_of_recording(out)
        typer.echo(f"wrote {out}: {raw} bus messages"
                   + (f", {counts['_drops']} left out:" if dropped else ", none left out"))
        for key, (n, why) in sorted(dropped.items()):
            typer.echo(f"  {key}: {n} left out ({why})")

    @app.command("export")
    def export(
        run_dir: Annotated[Path, typer.Argument(help="A complete run directory.")],
        mcap: Annotated[bool, typer.Option("--mcap", help="Write MCAP (the only format).")] = False,
        out: Annotated[Path | None, typer.Option(
            help="Output file [default: RUN_DIR/run.mcap].")] = None,
        team: Annotated[str, typer.Option(help="Team namespace of the raw channels.")] = "run",
    ) -> None:
        """Export a run directory's logs as MCAP, in the format of swarm record."""
        from swarm_agent.record import export_run_dir

        if not mcap:
            fail("swarm export", "give --mcap (the only export format)")
        target = out if out is not None else run_dir / "run.mcap"
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        columns = (TextColumn(f"export {run_dir.name}"), BarColumn(),
                   TextColumn("{task.completed}/{task.total} ticks"), TimeElapsedColumn())
        try:  # progress on stderr, so that stdout keeps the one result line
            with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
                task = bar.add_task("export", total=None)
                counts = export_run_dir(run_dir, target, team=team, progress=lambda k, n: (
                    bar.update(task, completed=k, total=n)))
        except (ValueError, OSError) as exc:
            fail("swarm export", str(exc), code=1)
        typer.echo(f"wrote {target}: {sum(counts.values())} messages on {len(counts)} topics")

    @app.command("replay")
    def replay(
        file: Annotated[Path, typer.Argument(help="A recording (swarm record or export).")],
        speed: Annotated[float, typer.Option(help="Playback rate (2: twice as fast).")] = 1.0,
        team: Annotated[str | None, typer.Option(
            help="Namespace to publish under [default: the recorded one].")] = None,
        connect: _Connect = _DEFAULT_CONNECT,
    ) -> None:
        """Publish a recording back onto a team namespace (the console can watch it)."""
        from swarm_agent.record import replay_recording

        try:
            sent = replay_recording(file, connect, team=team, speed=speed,
                                    stop=_stop_on_signals())
        except (RuntimeError, ValueError, OSError) as exc:
            fail("swarm replay", str(exc), code=1)
        typer.echo(f"replayed {sent} messages")
