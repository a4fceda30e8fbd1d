"""``shape-server``: publishes a scenario's shape schedule (see :mod:`shape_server.server`)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Annotated

import typer

from swarm_agent.bus.session import BusConnectError
from swarm_agent.config_io import params_from
from swarm_agent.core import get_scenario
from swarm_agent.entrypoint import fail, options, run_app, setup_logging, watch_parent

from .server import ShapeServerConfig, run_shape_server

__all__ = ["app", "main"]

_PROG = "shape-server"
_ALLOWED = {"scenario", "team", "connect", "period_s", "lease_ms"}

app = typer.Typer(rich_markup_mode=None, add_completion=False, pretty_exceptions_enable=False)


@app.command()
def serve(
    scenario: Annotated[str | None, typer.Option(help="Preset whose schedule to serve.")] = None,
    team: Annotated[str | None, typer.Option(help="Team namespace [default].")] = None,
    connect: Annotated[str | None, typer.Option(help="Router endpoint.")] = None,
    period: Annotated[float | None, typer.Option(help="Republication period, s [1].")] = None,
    config: Annotated[Path | None, typer.Option(help="JSON or TOML config file.")] = None,
    parent_pid: Annotated[int | None, typer.Option(
        help="Exit when this parent process is gone (set by swarm run).")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", help="Log at INFO level.")] = False,
) -> None:
    """Publish the formation's time-varying shape and serve live changes."""
    setup_logging(verbose)
    flags = {"scenario": scenario, "team": team, "connect": connect, "period_s": period}
    try:
        opts = options(config, flags, allowed=_ALLOWED)
        if opts.get("scenario") is None:
            raise ValueError("--scenario is required (or 'scenario' in the config file)")
        kw = {k: opts[k] for k in ("team", "connect", "period_s", "lease_ms") if k in opts}
        sc = get_scenario(str(opts["scenario"]))
        _, robot = params_from(opts)
        cfg = ShapeServerConfig(schedule=sc.schedule, robots=sc.robots, radius=robot.radius, **kw)
    except ValueError as exc:
        fail(_PROG, str(exc))
    stop = threading.Event()
    watch_parent(parent_pid, stop)
    try:
        code = run_shape_server(cfg, stop=stop)
    except BusConnectError as exc:
        fail(_PROG, str(exc), code=1)
    raise typer.Exit(code=code)


def main() -> None:
    """Console-script entry point (a usage error is one line, exit 2)."""
    run_app(app, _PROG)


if __name__ == "__main__":
    main()
