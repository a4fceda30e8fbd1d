"""``world-sim``: the process that owns the true robot states (see :mod:`world_sim.process`)."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Annotated, Any

import typer

from swarm_agent.bus.session import BusConnectError
from swarm_agent.config_io import params_from
from swarm_agent.core import get_scenario
from swarm_agent.entrypoint import (
    check_writable_dir,
    fail,
    options,
    run_app,
    setup_logging,
    watch_parent,
)

from .backends import parse_backends
from .config import WorldConfig, resolve_mode
from .process import WorldResult, run_world
from .rundir import code_version, existing_run, write_run_dir
from .streamlog import StreamLogs
from .summary import summarize

__all__ = ["app", "main", "write_result"]

_PROG = "world-sim"
_ALLOWED = {"scenario", "robots", "mode", "rate_hz", "dt", "duration", "seed", "team",
            "connect", "sensor_range", "deadline_s", "wait_agents_s", "cmd_timeout_s",
            "state_rate_hz", "lease_ms", "backends", "roster_policy", "faults"}

app = typer.Typer(rich_markup_mode=None, add_completion=False, pretty_exceptions_enable=False)


def _config(opts: dict[str, Any]) -> WorldConfig:
    if opts.get("scenario") is None:
        raise ValueError("--scenario is required (or 'scenario' in the config file)")
    sc = get_scenario(str(opts["scenario"]))
    params, robot = params_from(opts)
    dt = float(opts.get("dt", 0.05))
    if opts.get("rate_hz") is not None:
        rate = float(opts["rate_hz"])
        if not rate > 0.0:
            raise ValueError(f"--rate must be positive, got {rate}")
        dt = 1.0 / rate
    kw: dict[str, Any] = {k: opts[k] for k in ("mode", "seed", "team", "connect", "sensor_range", "deadline_s",
                               "wait_agents_s", "cmd_timeout_s", "state_rate_hz", "lease_ms",
                               "roster_policy", "faults") if k in opts}
    specs = opts.get("backends", [])
    if isinstance(specs, str) or not all(isinstance(x, str) for x in specs):
        raise ValueError("'backends' must be a list of backend specs such as [\"0-2=pioneer\"]")
    kw["backends"] = tuple(specs)
    kw["mode"] = resolve_mode(opts.get("mode"), kw["backends"], int(opts.get("robots", sc.robots)))
    return WorldConfig(scenario=sc, robots=int(opts.get("robots", sc.robots)),
                       duration=float(opts.get("duration", sc.duration)), dt=dt, params=params,
                       robot=robot, **kw)


def write_result(out: Path, result: WorldResult, config: WorldConfig, *,
                 figures: bool) -> dict[str, Any]:
    """Write a run directory in ``swarm sim``'s format; the summary is written last."""
    c = config
    summary = summarize(result.log, scenario=c.scenario, robots=c.robots, duration=c.duration,
                        dt=c.dt, seed=c.seed, params=c.params, robot=c.robot,
                        code_version=code_version(), extra={"distributed": result.stats},
                        backends=parse_backends(c.backends, c.robots))
    write_run_dir(out, result.log, summary, figures=figures, gif=figures)
    return summary


@app.command()
def world(
    scenario: Annotated[str | None, typer.Option(help="Preset, e.g. S2.")] = None,
    robots: Annotated[int | None, typer.Option(help="Team size [preset's].")] = None,
    mode: Annotated[str | None, typer.Option(
        help="lockstep, realtime or auto [auto: lockstep unless a ros2 robot is in].")] = None,
    rate: Annotated[float | None, typer.Option(help="Real-time step rate, Hz [1/dt].")] = None,
    dt: Annotated[float | None, typer.Option(help="Step, s [0.05].")] = None,
    state_rate: Annotated[float | None, typer.Option(
        help="Real time: states published at this rate, Hz (the agents' loop rate) [10].")] = None,
    duration: Annotated[float | None, typer.Option(help="Run length, s [preset's].")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of random starts [0].")] = None,
    team: Annotated[str | None, typer.Option(help="Team namespace [default].")] = None,
    connect: Annotated[str | None, typer.Option(help="Router endpoint.")] = None,
    config: Annotated[Path | None, typer.Option(help="JSON or TOML config file.")] = None,
    out: Annotated[Path | None, typer.Option(help="Write a run directory here.")] = None,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip figures.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite a run already in --out.")] = False,
    deadline_s: Annotated[float | None, typer.Option(help="Lockstep tick deadline, s.")] = None,
    wait_s: Annotated[float | None, typer.Option(help="Wait for agents, s [60].")] = None,
    faults: Annotated[str | None, typer.Option(
        help="Inject faults on received commands, e.g. 'cmd:drop=0.2,delay_ms=100,jitter_ms=50'.")] = None,
    roster_policy: Annotated[str | None, typer.Option(
        help="Slots once agents are missing: respace (close the gap) or hold [respace].")] = None,
    parent_pid: Annotated[int | None, typer.Option(
        help="Exit when this parent process is gone (set by swarm run).")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", help="Log at INFO level.")] = False,
    backend: Annotated[list[str] | None, typer.Option(
        help="Robots' backend, repeatable: KIND or IDS=KIND[:opt=value,...] "
             "(ideal, pioneer, ros2, mujoco), e.g. --backend 0-2=pioneer.")] = None,
) -> None:
    """Own the true robot states, integrate commands and emulate the range sensors."""
    setup_logging(verbose)
    flags = {"scenario": scenario, "robots": robots, "mode": mode, "rate_hz": rate, "dt": dt,
             "state_rate_hz": state_rate, "duration": duration, "seed": seed, "team": team, "connect": connect,
             "deadline_s": deadline_s, "wait_agents_s": wait_s, "backends": backend or None,
             "roster_policy": roster_policy, "faults": faults}
    try:
        cfg = _config(options(config, flags, allowed=_ALLOWED))
        if out is not None:
            check_writable_dir(out, "--out")
        found = None if out is None or force else existing_run(out)
        if found:
            raise ValueError(f"--out {out} already holds a run ({found}); pass --force to "
                             "overwrite it, or choose another directory")
    except ValueError as exc:
        fail(_PROG, str(exc))
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    watch_parent(parent_pid, stop)
    stream = StreamLogs(out, cfg.robots) if out is not None else None
    try:
        result = run_world(cfg, stop=stop, on_sample=None if stream is None else stream.append)
    except (TimeoutError, BusConnectError) as exc:
        fail(_PROG, str(exc), code=1)
    except ValueError as exc:  # a backend option only its backend can check (e.g. ros2 format)
        fail(_PROG, f"--backend: {exc}")
    finally:
        if stream is not None:
            stream.close()
    if result is None:
        fail(_PROG, "stopped before the end of the run; nothing was written", code=130)
    if out is not None:
        write_result(out, result, cfg, figures=not no_figures)
        typer.echo(f"run directory: {out}")


def main() -> None:
    """Console-script entry point (a usage error is one line, exit 2)."""
    run_app(app, _PROG)


if __name__ == "__main__":
    main()
