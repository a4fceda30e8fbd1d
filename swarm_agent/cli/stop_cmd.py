"""``swarm stop``: the team's emergency stop (latched; ``--release`` lifts it)."""

from __future__ import annotations

from typing import Annotated

import typer

from swarm_agent.bus.client import send_stop
from swarm_agent.entrypoint import check_seconds, fail

from .companion import DEFAULT_CONNECT, RunOpt, target

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    """Attach ``swarm stop`` to ``app``."""

    @app.command("stop")
    def stop(
        release: Annotated[bool, typer.Option(
            "--release", help="Lift a latched stop instead of engaging it.")] = False,
        reason: Annotated[str, typer.Option(help="Why (logged by every receiver).")] = "operator",
        connect: Annotated[str | None, typer.Option(
            help=f"Router endpoint [default: {DEFAULT_CONNECT}].")] = None,
        team: Annotated[str | None, typer.Option(help="Team namespace [default: run].")] = None,
        run: RunOpt = None,
        wait_s: Annotated[float, typer.Option(
            help="Collect agents' acknowledgements for this long, s (0: fire and forget).")] = 3.0,
        robots: Annotated[int | None, typer.Option(
            help="Stop waiting once this many agents have acknowledged.")] = None,
    ) -> None:
        """Emergency stop: every agent and the world-sim command zero wheel speeds.

        The stop is latched by every receiver until swarm stop --release.
        """
        try:
            check_seconds(wait_s, "--wait-s", lo=0.0, hi=600.0, lo_open=False)
        except ValueError as exc:
            fail("swarm stop", str(exc))
        if robots is not None and robots < 1:
            fail("swarm stop", f"--robots must be >= 1, got {robots}")
        connect, team = target("swarm stop", run, connect, team)

        try:
            acked = send_stop(connect, team, engaged=not release, reason=reason,
                              wait_s=wait_s, expect=robots)
        except (RuntimeError, ValueError) as exc:
            fail("swarm stop", str(exc), code=1)
        what = "released" if release else "engaged"
        if wait_s > 0:
            typer.echo(f"stop {what} on team {team}: {len(acked)} agent(s) acknowledged "
                       f"{sorted(acked)}")
            if robots is not None and len(acked) < robots:
                fail("swarm stop", f"only {len(acked)} of {robots} agents acknowledged within "
                     f"{wait_s} s", code=1)
        else:
            typer.echo(f"stop {what} on team {team}")
