"""``swarm stop``: the team's emergency stop (latched; ``--release`` lifts it)."""

from __future__ import annotations

import getpass
import socket
import threading
import time
from typing import Annotated

import typer

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import validate_endpoint

__all__ = ["register", "send_stop"]

_DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def send_stop(connect: str, team: str, *, engaged: bool = True, reason: str = "",
              source: str | None = None, wait_s: float = 0.0,
              expect: int | None = None) -> set[int]:
    """Publish the team's stop (or its release) and optionally collect acknowledgements.

    Parameters
    ----------
    connect : str
        Router endpoint.
    team : str
        Team namespace.
    engaged : bool
        True engages the stop (every agent and the world-sim command zero wheel speeds
        until released); False releases it.
    reason, source : str
        Who sent it and why (at most 64 characters each; longer text is cut).
    wait_s : float
        Listen this long on the agents' health reports for acknowledgements (0: do not).
    expect : int, optional
        Stop listening early once this many agents have acknowledged.

    Returns
    -------
    set of int
        Ids of the agents whose health report shows the requested state.
    """
    from swarm_agent.bus.session import open_client

    team = keys.validate_team(team)
    who = source or f"{getpass.getuser()}@{socket.gethostname()}"
    payload = schema.encode_stop(schema.StopMsg(engaged, time.time(), who[:64], reason[:64]))
    acked: set[int] = set()
    done = threading.Event()

    def on_diag(sample: object) -> None:
        try:
            h = schema.decode_health(sample.payload.to_bytes())  # type: ignore[attr-defined]
        except schema.SchemaError:
            return
        if h.role == "agent" and h.counters.get("estop") == int(engaged):
            acked.add(h.id)
            if expect is not None and len(acked) >= expect:
                done.set()

    with open_client(connect) as session:
        sub = session.declare_subscriber(keys.robot_wildcard(team, "diag"), on_diag)
        try:
            session.put(keys.stop_key(team), payload)
            end = time.monotonic() + wait_s
            while wait_s > 0 and not done.is_set() and time.monotonic() < end:
                done.wait(min(0.25, max(0.0, end - time.monotonic())))
                session.put(keys.stop_key(team), payload)  # re-send: late joiners, lost puts
        finally:
            sub.undeclare()
    return acked


def register(app: typer.Typer) -> None:
    """Attach ``swarm stop`` to ``app``."""
    from .common import fail

    @app.command("stop")
    def stop(
        release: Annotated[bool, typer.Option(
            "--release", help="Lift a latched stop instead of engaging it.")] = False,
        reason: Annotated[str, typer.Option(help="Why (logged by every receiver).")] = "operator",
        connect: Annotated[str, typer.Option(help="Router endpoint.")] = _DEFAULT_CONNECT,
        team: Annotated[str, typer.Option(help="Team namespace.")] = "run",
        wait_s: Annotated[float, typer.Option(
            help="Collect agents' acknowledgements for this long, s (0: fire and forget).")] = 3.0,
        robots: Annotated[int | None, typer.Option(
            help="Stop waiting once this many agents have acknowledged.")] = None,
    ) -> None:
        """Emergency stop: every agent and the world-sim command zero wheel speeds.

        The stop is latched by every receiver until swarm stop --release.
        """
        if not 0.0 <= wait_s <= 600.0:
            fail("swarm stop", f"--wait-s must be in [0, 600], got {wait_s}")
        if robots is not None and robots < 1:
            fail("swarm stop", f"--robots must be >= 1, got {robots}")
        try:
            validate_endpoint(connect)
            keys.validate_team(team)
        except ValueError as exc:
            fail("swarm stop", f"--connect/--team: {exc}")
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
