"""``swarm sim`` (run a preset in process) and ``swarm report`` (Table 1 against the paper).

Both commands parse and check their arguments here, then call :func:`run_sim` or
:func:`report_rows`. Bad input exits with code 2 and one line on stderr that says what is
wrong and what is allowed; it never shows a traceback.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from swarm_agent.core import (
    COMPOSITIONS,
    GAIN_MODES,
    READINGS,
    SCENARIOS,
    TABLE1_KEYS,
    ControllerParams,
    RobotParams,
    RuleBase,
    Scenario,
    get_scenario,
)
from swarm_agent.core.jit import enabled as jit_enabled
from swarm_agent.core.params import HEADING_MODES
from world_sim.report import EXTRA_HEADINGS as _EXTRA_HEADINGS
from world_sim.report import HEADINGS as _HEADINGS
from world_sim.report import fmt as _fmt
from world_sim.report import markdown_table, report_rows

from .common import fail

__all__ = ["SimConfig", "register", "report_rows", "run_sim"]



class _BadInputError(Exception):
    """A user error: reported as one line, exit code 2."""


@dataclass(frozen=True)
class SimConfig:
    """Everything ``swarm sim`` needs, checked.

    Attributes
    ----------
    scenario : Scenario
        The preset.
    robots : int
        Team size.
    duration, dt : float
        Length of the run and control period, s.
    seed : int
        Seed of random starts.
    params : ControllerParams
        Controller settings.
    rulebase : RuleBase or None
        TS rule base (``gains="fuzzy"`` only).
    rulebase_source : str or None
        Where it came from (a path, or the package's shipped file), for the summary.
    out : Path
        Run directory (exists and is writable).
    figures : bool
        Draw figures and the GIF.
    progress : bool
        Show a progress bar.
    backends : tuple of str
        ``--backend`` specs (see :mod:`world_sim.backends.team`); the preset's hardware
        robots default to ``pioneer``.
    """

    scenario: Scenario
    robots: int
    duration: float
    dt: float
    seed: int
    params: ControllerParams
    rulebase: RuleBase | None
    rulebase_source: str | None
    out: Path
    figures: bool
    progress: bool
    backends: tuple[str, ...] = ()


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise _BadInputError(f"--{name} must be one of {', '.join(allowed)}; got {value!r}")
    return value


def _rulebase(gains: str, path: Path | None) -> RuleBase | None:
    from swarm_agent.rulebase_io import DEFAULT_RULEBASE, load_rulebase

    if gains != "fuzzy":
        if path is not None:
            raise _BadInputError(f"--rulebase applies to --gains fuzzy only, not --gains {gains}")
        return None
    if path is None:
        shipped = resources.files("swarm_agent.core").joinpath("data", DEFAULT_RULEBASE)
        if not shipped.is_file():
            raise _BadInputError(
                f"the shipped fuzzy rule base swarm_agent/core/data/{DEFAULT_RULEBASE} is "
                "missing; regenerate it with `swarm fuzzy identify`, pass --rulebase FILE, "
                "or use --gains fixed")
    try:
        return load_rulebase(path)
    except ValueError as exc:
        raise _BadInputError(f"{exc} (--rulebase needs a JSON rule base file)") from None


def _writable_dir(out: Path, *, force: bool = False) -> Path:
    if not force:
        from world_sim.rundir import existing_run

        found = existing_run(out)
        if found:
            raise _BadInputError(f"--out {out} already holds a run ({found}); pass --force to "
                                 "overwrite it, or choose another directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        why = exc.strerror or exc
        raise _BadInputError(f"--out {out} is not a writable directory ({why})") from None
    return out


def parse_params(items: Iterable[str]) -> dict[str, Any]:
    """Parse ``NAME=VALUE`` controller settings (``--param``) into ControllerParams fields.

    Raises
    ------
    _BadInputError
        For an item without ``=``, an unknown field or a value of the wrong type.
    """
    import dataclasses

    fields = {f.name: f for f in dataclasses.fields(ControllerParams)}
    out: dict[str, Any] = {}
    for item in items:
        name, eq, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not eq:
            raise _BadInputError(f"--param expects NAME=VALUE, got {item!r}")
        if name not in fields:
            raise _BadInputError(f"--param: unknown controller setting {name!r}; known: "
                                 f"{', '.join(sorted(fields))}")
        default = getattr(ControllerParams(), name)
        if isinstance(default, bool):
            word = text.strip().lower()
            if word not in ("true", "false", "1", "0", "on", "off"):
                raise _BadInputError(f"--param {name} needs true or false, got {text!r}")
            out[name] = word in ("true", "1", "on")
            continue
        if isinstance(default, str):
            out[name] = text.strip()
            continue
        try:
            value = float(text)
        except ValueError:
            raise _BadInputError(f"--param {name} needs a number, got {text!r}") from None
        out[name] = value
    return out


def _config(
    scenario: str, *, robots: int | None, duration: float | None, dt: float, seed: int,
    gains: str, composition: str, heading: str | None, out: Path | None, quiet: bool,
    figures: bool, rulebase: Path | None, backends: list[str] | None = None,
    param: list[str] | None = None, force: bool = False,
) -> SimConfig:
    try:
        sc = get_scenario(scenario)
    except ValueError:
        known = ", ".join(SCENARIOS)
        raise _BadInputError(f"unknown scenario {scenario!r}; choose one of {known} or a "
                             f"paper reading: {', '.join(READINGS)}") from None
    n = sc.robots if robots is None else robots
    if n < 1:
        raise _BadInputError(f"--robots must be an integer >= 1; got {n}")
    length = sc.duration if duration is None else duration
    if not (math.isfinite(length) and length > 0.0):
        raise _BadInputError(f"--duration must be a positive number of seconds; got {length}")
    if not (math.isfinite(dt) and 0.0 < dt <= length):
        raise _BadInputError(f"--dt must be a positive number of seconds, at most --duration "
                             f"({length:g}); got {dt}")
    if seed < 0:
        raise _BadInputError(f"--seed must be an integer >= 0; got {seed}")
    changes: dict[str, Any] = {
        "gains": _choice("gains", gains, GAIN_MODES),
        "composition": _choice("composition", composition, COMPOSITIONS),
    }
    if heading is not None:
        changes["heading_mode"] = _choice("heading", heading, HEADING_MODES)
    changes.update(parse_params(param or ()))
    try:
        params = ControllerParams(**changes)
    except ValueError as exc:
        raise _BadInputError(str(exc)) from None
    rb = _rulebase(gains, rulebase)
    source = None if rb is None else str(rulebase or "shipped swarm_agent/core/data")
    from world_sim.backends import default_specs, parse_backends

    whole = [sc.backend] if sc.backend else []  # a reading's backend holds for any size
    specs = tuple(default_specs(sc) if n == sc.robots else whole) + tuple(backends or ())
    try:
        parse_backends(specs, n)
    except ValueError as exc:
        raise _BadInputError(f"--backend: {exc}") from None
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    target = Path("runs") / f"{sc.name}-{stamp}" if out is None else out
    return SimConfig(scenario=sc, robots=n, duration=length, dt=dt, seed=seed, params=params,
                     rulebase=rb, rulebase_source=source,
                     out=_writable_dir(target, force=force),
                     figures=figures, progress=not quiet, backends=specs)


def run_sim(config: SimConfig, *, console: Console) -> dict[str, Any]:
    """Run a preset in process and write its run directory.

    Parameters
    ----------
    config : SimConfig
        Checked settings.
    console : Console
        Where the progress bar goes.

    Returns
    -------
    dict
        The summary written to ``config.out / "summary.json"``.

    Raises
    ------
    _BadInputError
        If the start cannot be placed (too many robots for a random start).
    """
    from world_sim.backends import BackendTeam, parse_backends
    from world_sim.engine import initial_poses, simulate
    from world_sim.rundir import code_version, write_run_dir
    from world_sim.summary import summarize

    robot = RobotParams()
    c = config
    try:
        q0 = initial_poses(c.scenario, c.robots, seed=c.seed, robot=robot)
    except ValueError as exc:
        raise _BadInputError(f"{exc}; use fewer --robots") from None
    columns = (TextColumn("{task.description}"), BarColumn(),
               TextColumn("{task.percentage:>5.1f}%"), TimeElapsedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, console=console, disable=not c.progress, transient=True) as bar:
        task = bar.add_task(f"{c.scenario.name} x{c.robots}", total=round(c.duration / c.dt) + 1)

        def tick(step: int, total: int) -> None:
            if step % 25 == 0 or step == total:
                bar.update(task, completed=step)

        assignment = parse_backends(c.backends, c.robots)
        try:
            team = BackendTeam(assignment, robot=robot, seed=c.seed)
        except ValueError as exc:
            raise _BadInputError(f"--backend: {exc}") from None
        log = simulate(c.scenario, robots=c.robots, duration=c.duration, dt=c.dt, seed=c.seed,
                       params=c.params, robot=robot, rulebase=c.rulebase, q0=q0, progress=tick,
                       backends=team)
        bar.update(task, description="writing the run directory")
        summary = summarize(log, scenario=c.scenario, robots=c.robots, duration=c.duration,
                            dt=c.dt, seed=c.seed, params=c.params, robot=robot,
                            code_version=code_version(),
                            extra={"rulebase": c.rulebase_source,
                                   "backend_health": team.health(),
                                   "team_kernel": "numba" if jit_enabled(False) else "numpy"},
                            backends=assignment)
        write_run_dir(c.out, log, summary, figures=c.figures, gif=c.figures)
    return summary


_HEADING_HELP = (f"sigma2 heading: {' or '.join(HEADING_MODES)} "
                 f"(default: {ControllerParams().heading_mode}).")
_BACKEND_HELP = ("Robots' backend, repeatable: KIND or IDS=KIND[:opt=value,...], e.g. "
                 "--backend 0-2=pioneer:tracker_period=0.1 (ideal, pioneer; E1-E8 put their "
                 "hardware robots on pioneer by default).")


def _print_report(runs: list[list[list[str]]], *, markdown: bool, console: Console) -> None:
    """Print the rows of :func:`report_rows` for several runs.

    Markdown gets one wide table (a line per row); the terminal gets one narrow table per
    run, with the quantities down the side, so that it fits 80 columns.
    """
    head = ["run", "row", *(_HEADINGS[k] for k in TABLE1_KEYS), *_EXTRA_HEADINGS]
    if markdown:
        text = markdown_table(head, [r for rows in runs for r in rows])
        console.print(text, markup=False, highlight=False, soft_wrap=True)
        return
    for rows in runs:
        table = Table(title=f"Table 1: {rows[0][0]}", title_justify="left")
        table.add_column("quantity")
        for r in rows:
            table.add_column("paper" if r[1] == "paper" else r[1], justify="right")
        for j, h in enumerate(head[2:], start=2):
            table.add_row(h, *(r[j] for r in rows), end_section=j == len(TABLE1_KEYS) + 1)
        console.print(table)


def register(app: typer.Typer) -> None:
    """Attach ``sim`` and ``report`` to ``app``."""

    @app.command("sim")
    def sim(
        scenario: Annotated[str, typer.Argument(
            help=f"Preset: {', '.join(SCENARIOS)}; or a paper reading: {', '.join(READINGS)} "
                 "(docs/results.md).")],
        robots: Annotated[
            int | None, typer.Option(help="Team size (default: the preset's).")] = None,
        duration: Annotated[
            float | None, typer.Option(help="Run length, s (default: the preset's).")] = None,
        dt: Annotated[float, typer.Option(help="Control period, s.")] = 0.05,
        seed: Annotated[int, typer.Option(help="Seed of random starts.")] = 0,
        gains: Annotated[str, typer.Option(help=", ".join(GAIN_MODES) + ".")] = "fuzzy",
        composition: Annotated[
            str, typer.Option(help=", ".join(COMPOSITIONS) + ".")] = "paper",
        heading: Annotated[str | None, typer.Option(
            help=_HEADING_HELP)] = None,
        out: Annotated[Path | None, typer.Option(
            help="Run directory (default: runs/<scenario>-<timestamp>).")] = None,
        quiet: Annotated[bool, typer.Option(
            "--quiet", help="No progress bar or table; print only the run directory.")] = False,
        no_figures: Annotated[bool, typer.Option(
            "--no-figures", help="Skip the PNG figures and the GIF.")] = False,
        rulebase: Annotated[Path | None, typer.Option(
            help="TS rule base JSON (default: the shipped one).")] = None,
        backend: Annotated[list[str] | None, typer.Option(
            help=_BACKEND_HELP)] = None,
        param: Annotated[list[str] | None, typer.Option(
            help="Controller setting NAME=VALUE, repeatable, e.g. --param detour_clearance=0 "
                 "(fields of ControllerParams, docs/interpretation.md).")] = None,
        force: Annotated[bool, typer.Option(
            "--force", help="Overwrite a run already in --out.")] = False,
        jit: Annotated[bool, typer.Option(
            "--jit", help="Compiled team kernel (numba, the 'jit' extra; same as SWARM_JIT=1). "
                          "The first run compiles for ~10 s, later runs load the cache.")] = False,
    ) -> None:
        """Run a preset (S1-S4, E1-E8) with the whole team in process."""
        console = Console()
        try:
            if jit:
                from swarm_agent.core import jit as jit_backend

                if not jit_backend.available():
                    raise _BadInputError("--jit needs numba: pip install 'nsb-swarm[jit]'")
                os.environ["SWARM_JIT"] = "1"
            config = _config(scenario, robots=robots, duration=duration, dt=dt, seed=seed,
                             gains=gains, composition=composition, heading=heading, out=out,
                             quiet=quiet, figures=not no_figures, rulebase=rulebase,
                             backends=backend, param=param, force=force)
            summary = run_sim(config, console=console)
        except _BadInputError as exc:
            fail("swarm sim", str(exc))
        if not quiet:
            _print_report([report_rows(summary, str(config.out))], markdown=False,
                          console=console)
            sep, spacing = summary["min_separation_m"], summary["min_slot_spacing_m"]
            console.print(f"min separation {_fmt(sep, digits=3)} m; smallest slot spacing the "
                          f"shape demands {_fmt(spacing, digits=3)} m", highlight=False)
        console.print(f"run directory: {config.out}", markup=False, highlight=False,
                      soft_wrap=True)

    @app.command("report")
    def report(
        dirs: Annotated[list[Path], typer.Argument(help="Run directories.")],
        markdown: Annotated[bool, typer.Option(
            "--markdown", help="Print a markdown table (for docs/results.md).")] = False,
    ) -> None:
        """Print Table 1 of run directories next to the paper's rows."""
        from world_sim.rundir import read_summary

        runs: list[list[list[str]]] = []
        for d in dirs:
            try:
                runs.append(report_rows(read_summary(d), str(d)))
            except ValueError as exc:
                fail("swarm report", str(exc))
            except (KeyError, TypeError, AttributeError) as exc:
                fail("swarm report", f"{d}: malformed summary.json ({type(exc).__name__}: {exc})")
        _print_report(runs, markdown=markdown, console=Console())
