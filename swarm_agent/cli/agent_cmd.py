"""``swarm-agent``: one robot's process (see :mod:`swarm_agent.agent`)."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Annotated

import typer

from swarm_agent.agent import AgentConfig, run_agent
from swarm_agent.bus.session import BusConnectError
from swarm_agent.config_io import params_from

from .common import fail, options, parse_ids, setup_logging, watch_parent

__all__ = ["app", "main"]

_PROG = "swarm-agent"
_ALLOWED = {"id", "neighbors", "team", "connect", "robots", "mode", "rate_hz", "stale_s",
            "ready_timeout_s", "rulebase", "lease_ms", "faults", "shape_stale_s"}

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)


def _config(flags: dict[str, object], config: Path | None) -> AgentConfig:
    opts = options(config, flags, allowed=_ALLOWED)
    if opts.get("id") is None:
        raise ValueError("--id is required (or 'id' in the config file)")
    rid = int(opts["id"])
    nb = opts.get("neighbors")
    if isinstance(nb, str):
        nb = parse_ids(nb)
    robots = opts.get("robots")
    if nb is None:
        if robots is None:
            raise ValueError("give --neighbors I,J or --robots N (ring neighbours)")
        nb = ((rid - 1) % int(robots), (rid + 1) % int(robots))
    nb = tuple(int(j) for j in nb)
    if robots is not None and any(j >= int(robots) for j in (rid, *nb)):
        raise ValueError(f"ids must be below --robots {robots}; got id {rid}, neighbours {nb}")
    if len(nb) != 2:
        raise ValueError(f"--neighbors needs exactly two ids; got {nb}")
    params, robot = params_from(opts)
    extra = {k: opts[k] for k in ("team", "connect", "mode", "rate_hz", "stale_s",
                                  "ready_timeout_s", "lease_ms", "faults", "shape_stale_s")
             if k in opts}
    rb = opts.get("rulebase")
    return AgentConfig(robot_id=rid, neighbors=(nb[0], nb[1]), params=params, robot=robot,
                       rulebase=None if rb is None else Path(rb), **extra)


@app.command()
def agent(
    robot_id: Annotated[int | None, typer.Option("--id", help="This robot's id.")] = None,
    neighbors: Annotated[str | None, typer.Option(
        help="Ring neighbours I,J [default: id-1,id+1 mod --robots].")] = None,
    team: Annotated[str | None, typer.Option(help="Team namespace [default: default].")] = None,
    connect: Annotated[str | None, typer.Option(
        help="Router endpoint [default: tcp/127.0.0.1:7447].")] = None,
    config: Annotated[Path | None, typer.Option(help="JSON or TOML config file.")] = None,
    robots: Annotated[int | None, typer.Option(help="Team size (checks ids).")] = None,
    mode: Annotated[str | None, typer.Option(help="lockstep or realtime.")] = None,
    rate: Annotated[float | None, typer.Option(help="Real-time loop rate, Hz [10].")] = None,
    stale_s: Annotated[float | None, typer.Option(help="Data older than this is lost, s.")] = None,
    gains: Annotated[str | None, typer.Option(help="fuzzy, fixed or oracle.")] = None,
    composition: Annotated[str | None, typer.Option(help="paper, soft, position_first.")] = None,
    rulebase: Annotated[Path | None, typer.Option(help="TS rule base JSON.")] = None,
    faults: Annotated[str | None, typer.Option(
        help="Inject faults on received messages, e.g. '*:drop=0.2,delay_ms=100,jitter_ms=50,seed=1'"
             " (see swarm_agent/bus/faults.py).")] = None,
    parent_pid: Annotated[int | None, typer.Option(
        help="Exit when this parent process is gone (set by swarm run).")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", help="Log at INFO level.")] = False,
) -> None:
    """Run one robot's decentralized NSB controller on the Zenoh bus."""
    setup_logging(verbose)
    flags: dict[str, object] = {
        "id": robot_id, "neighbors": neighbors, "team": team, "connect": connect,
        "robots": robots, "mode": mode, "rate_hz": rate, "stale_s": stale_s,
        "rulebase": None if rulebase is None else str(rulebase), "faults": faults,
    }
    try:
        cfg = _config(flags, config)
        if gains is not None or composition is not None:
            changes = {k: v for k, v in (("gains", gains), ("composition", composition)) if v}
            cfg = dataclasses.replace(cfg, params=cfg.params.replace(**changes))
    except ValueError as exc:
        fail(_PROG, str(exc))
    stop = threading.Event()
    watch_parent(parent_pid, stop)
    try:
        code = run_agent(cfg, stop=stop)
    except (TimeoutError, ValueError, BusConnectError) as exc:
        fail(_PROG, str(exc), code=1)
    raise typer.Exit(code=code)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
