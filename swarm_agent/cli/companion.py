"""What the companion commands share: which team to talk to (``--run DIR`` or the flags)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated

import typer

from swarm_agent.bus import keys
from swarm_agent.bus.session import validate_endpoint
from swarm_agent.endpoint import ENDPOINT_NAME, read_endpoint
from swarm_agent.entrypoint import fail

__all__ = ["DEFAULT_CONNECT", "RUN_WAIT_S", "RunOpt", "target"]

#: How long ``--run DIR`` waits for a starting run's endpoint.json, s.
RUN_WAIT_S = 60.0

#: Router endpoint of the companion commands when neither --run nor --connect is given.
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"

#: The companion commands' ``--run DIR`` option.
RunOpt = Annotated[Path | None, typer.Option(
    "--run", help="Run directory of a `swarm run`: its endpoint.json gives the router, the team "
    "and (secure profile) the operator's certificate; instead of --connect/--team. Waits up "
    "to 60 s for a run that is still starting.")]


def target(prog: str, run: Path | None, connect: str | None,
           team: str | None) -> tuple[str, str]:
    """Router endpoint and team of a companion command: from ``--run DIR`` or the flags.

    With ``run``, ``endpoint.json`` of that run directory gives both, and in the secure
    profile the operator's certificate (``SWARM_TLS_*`` already set win). Bad input (both
    ways given, no such file, a run that has ended) is one error line.
    """
    if run is None:
        connect, team = connect or DEFAULT_CONNECT, team or keys.DEFAULT_TEAM
        try:
            validate_endpoint(connect)
            keys.validate_team(team)
        except ValueError as exc:
            fail(prog, f"--connect/--team: {exc}")
        return connect, team
    if connect is not None or team is not None:
        fail(prog, "give --run, or --connect and --team, not both")
    deadline = time.monotonic() + RUN_WAIT_S
    while not (Path(run) / ENDPOINT_NAME).exists() and time.monotonic() < deadline:
        time.sleep(0.2)  # a run that is starting: swarm run writes the file once its team is up
    try:
        where = read_endpoint(run)
    except ValueError as exc:
        fail(prog, f"--run: {exc} (waited {RUN_WAIT_S:g} s)")
    if not where.alive():
        fail(prog, f"--run: the run in {run} has ended (its launcher, pid {where.pid}, is gone)",
             code=1)
    if not any(os.environ.get(k) for k in where.tls_env()):
        os.environ.update(where.tls_env())
    return where.connect, where.team
