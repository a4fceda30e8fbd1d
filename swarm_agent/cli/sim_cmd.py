"""``swarm sim`` (run a preset in process) and ``swarm report`` (Table 1 against the paper).

Both commands parse and check their arguments here, then call :func:`run_sim` or
:func:`report_rows`. Bad input exits with code 2 and one line on stderr that says what is
wrong and what is allowed; it never shows a traceback.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from swarm_agent import rulebase_io  # its attributes read at call time, as a test patches them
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
from swarm_agent.core import jit as jit_backend
from swarm_agent.core.jit import enabled as jit_enabled
from swarm_agent.core.limits import MAX_SIM_ROBOTS, check_team_size
from swarm_agent.core.params import CONTROLLERS, HEADING_MODES, controller_preset
from swarm_agent.core.scaling import (
    LARGE_TEAMS,
    SLOT_MARGIN,
    large_team,
    scale_scenario,
    slot_clearance,
    team_scale,
)
from swarm_agent.entrypoint import fail
from world_sim.report import EXTRA_HEADINGS as _EXTRA_HEADINGS
from world_sim.report import HEADINGS as _HEADINGS
from world_sim.report import fmt as _fmt
from world_sim.report import markdown_table, paper_mismatch, report_rows

if TYPE_CHECKING:
    from world_sim.columnar import ChunkedLog
    from world_sim.engine import TeamLog
    from world_sim.runstats import RunStats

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
    team_scale : float
        Factor the preset's geometry was scaled by for the team (``--spacing``); 1 for the
        paper's presets at their team sizes.
    log_format : str
        ``csv`` (per-robot files), ``parquet`` (one columnar file streamed during the run)
        or ``auto`` (Parquet above ``world_sim.columnar.CSV_MAX_ROBOTS`` robots).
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
    team_scale: float = 1.0
    log_format: str = "auto"

    @property
    def columnar(self) -> bool:
        """Whether the run streams its samples to ``log.parquet``."""
        from world_sim.columnar import CSV_MAX_ROBOTS

        return self.log_format == "parquet" or (self.log_format == "auto"
                                                and self.robots > CSV_MAX_ROBOTS)


LOG_FORMATS = ("auto", "csv", "parquet")


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise _BadInputError(f"--{name} must be one of {', '.join(allowed)}; got {value!r}")
    return value


def _rulebase(gains: str, path: Path | None) -> RuleBase | None:
    if gains != "fuzzy":
        if path is not None:
            raise _BadInputError(f"--rulebase applies to --gains fuzzy only, not --gains {gains}")
        return None
    if path is None:
        shipped = resources.files("swarm_agent.core").joinpath("data", rulebase_io.DEFAULT_RULEBASE)
        if not shipped.is_file():
            raise _BadInputError(
                f"the shipped fuzzy rule base swarm_agent/core/data/{rulebase_io.DEFAULT_RULEBASE} is "
                "missing; regenerate it with `swarm fuzzy identify`, pass --rulebase FILE, "
                "or use --gains fixed")
    try:
        return rulebase_io.load_rulebase(path)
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


def _scaled(sc: Scenario, n: int, spacing: str, robot: RobotParams) -> tuple[Scenario, float]:
    """The preset scaled for ``n`` robots by the ``--spacing`` rule, and the factor.

    Raises
    ------
    _BadInputError
        For a bad ``--spacing``, a shape that would leave its bounds, or slots that overlap.
    """
    contact = 2.0 * robot.radius
    word = spacing.strip().lower()
    if word == "auto":
        want = None
    elif word == "paper":
        want = math.nan
    else:
        try:
            want = float(word)
        except ValueError:
            raise _BadInputError(f"--spacing must be auto, paper or a distance in metres; got "
                                 f"{spacing!r}") from None
        if not (math.isfinite(want) and want > contact):
            raise _BadInputError(f"--spacing must be more than two footprint radii ({contact:g} "
                                 f"m) so that slots do not overlap; got {spacing!r}")
    factor = 1.0 if want is not None and math.isnan(want) else team_scale(
        sc, n, radius=robot.radius, spacing=want)
    try:
        scaled = scale_scenario(sc, factor)
    except ValueError as exc:
        raise _BadInputError(f"--robots {n}: {sc.name} would have to grow x{factor:.4g} to keep "
                             f"its slots apart, beyond the shape's bounds ({exc}); use fewer "
                             "--robots") from None
    if (factor, n) != (1.0, sc.robots):  # the paper's own presets run as the paper ran them
        gap = slot_clearance(scaled.schedule, n)
        if gap < contact:
            raise _BadInputError(
                f"--robots {n}: {sc.name}'s slots would be {gap:.3g} m apart, closer than two "
                f"footprint radii ({contact:g} m), so robots would overlap; use --spacing auto "
                f"or --spacing {contact + SLOT_MARGIN:g}")
    return scaled, factor


def _config(
    scenario: str, *, robots: int | None, duration: float | None, dt: float, seed: int,
    gains: str, composition: str, heading: str | None, out: Path | None, quiet: bool,
    figures: bool, rulebase: Path | None, backends: list[str] | None = None,
    param: list[str] | None = None, force: bool = False, controller: str = "default",
    spacing: str = "auto", log_format: str = "auto", max_robots: int = MAX_SIM_ROBOTS,
) -> SimConfig:
    team = large_team(scenario)
    try:
        sc = team[0] if team is not None else get_scenario(scenario)
    except ValueError:
        known = ", ".join([*SCENARIOS, *LARGE_TEAMS])
        raise _BadInputError(f"unknown scenario {scenario!r}; choose one of {known} or a "
                             f"paper reading: {', '.join(READINGS)}") from None
    n = (team[1] if team is not None else sc.robots) if robots is None else robots
    try:
        check_team_size(n, hi=max_robots)  # swarm run: the bus's bound
    except ValueError as exc:
        raise _BadInputError(str(exc)) from None
    paper = sc
    sc, factor = _scaled(paper, n, spacing, RobotParams())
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
        params = controller_preset(_choice("controller", controller, CONTROLLERS), **changes)
    except ValueError as exc:
        raise _BadInputError(str(exc)) from None
    rb = _rulebase(gains, rulebase)
    source = None if rb is None else str(rulebase or "shipped swarm_agent/core/data")
    from world_sim.backends import default_specs, parse_backends

    whole = [paper.backend] if paper.backend else []  # a reading's backend holds for any size
    specs = tuple(default_specs(sc) if n == paper.robots else whole) + tuple(backends or ())
    try:
        assignment = parse_backends(specs, n)
    except ValueError as exc:
        raise _BadInputError(f"--backend: {exc}") from None
    _choice("log", log_format, LOG_FORMATS)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    target = Path("runs") / f"{sc.name}-{stamp}" if out is None else out
    config = SimConfig(scenario=sc, robots=n, duration=length, dt=dt, seed=seed, params=params,
                       rulebase=rb, rulebase_source=source,
                       out=_writable_dir(target, force=force),
                       figures=figures, progress=not quiet, backends=specs, team_scale=factor,
                       log_format=log_format)
    # an in-memory log holds every sample; a streamed (Parquet) one holds one chunk
    samples = round(length / dt) + 1
    from world_sim.columnar import CHUNK_ROWS

    _check_memory(n, min(samples, max(1, CHUNK_ROWS // n) + 1) if config.columnar else samples,
                  reported=bool(assignment.non_ideal()))
    if config.columnar:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise _BadInputError(f"a run of {n} robots writes a Parquet log, which needs "
                                 "pyarrow: pip install 'nsb-swarm[logs]' (or --log csv)") from None
    return config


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
    from world_sim.engine import simulate
    from world_sim.rundir import code_version, write_run_dir
    from world_sim.step import initial_poses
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
        sink: ChunkedLog | None = None
        if c.columnar:
            from world_sim.columnar import LOG_NAME, ChunkedLog
            from world_sim.rundir import SUMMARY_NAME

            (c.out / SUMMARY_NAME).unlink(missing_ok=True)  # the directory is changing now
            sink = ChunkedLog(c.out / LOG_NAME, c.robots, dt=c.dt, reported=not team.all_ideal,
                              meta={"scenario": c.scenario.name, "seed": c.seed})
        log: TeamLog | ChunkedLog
        reduced: TeamLog | RunStats
        if sink is None:
            log = reduced = simulate(
                c.scenario, robots=c.robots, duration=c.duration, dt=c.dt, seed=c.seed,
                params=c.params, robot=robot, rulebase=c.rulebase, q0=q0, progress=tick,
                backends=team)
        else:
            log = simulate(c.scenario, robots=c.robots, duration=c.duration, dt=c.dt, seed=c.seed,
                           params=c.params, robot=robot, rulebase=c.rulebase, q0=q0,
                           progress=tick, backends=team, log=sink)
            reduced = sink.close()
        bar.update(task, description="writing the run directory")
        summary = summarize(reduced, scenario=c.scenario, robots=c.robots, duration=c.duration,
                            dt=c.dt, seed=c.seed, params=c.params, robot=robot,
                            code_version=code_version(),
                            extra={"rulebase": c.rulebase_source,
                                   "backend_health": team.health(),
                                   "team_kernel": "numba" if jit_enabled(False) else "numpy",
                                   "team_scale": c.team_scale},
                            backends=assignment)
        write_run_dir(c.out, log, summary, figures=c.figures, gif=c.figures)
    return summary


CONTROLLER_HELP = ("default (this project's controller) or paper (the paper's method: every "
                   "departure switched off, docs/interpretation.md); --param, --heading, "
                   "--gains and --composition apply on top.")


def _check_memory(robots: int, samples: int, *, reported: bool) -> None:
    """Refuse a run whose log would not fit in the memory available now."""
    from world_sim.engine import memory_estimate

    need = memory_estimate(robots, samples, reported=reported)
    have = _available_bytes()
    if have is not None and need > have:
        raise _BadInputError(
            f"{robots} robots over {samples} samples need about {need / 2**30:.1f} GiB, "
            f"{have / 2**30:.1f} GiB are available; shorten --duration or use fewer --robots")


def _available_bytes() -> int | None:
    """Memory available to a new allocation (Linux ``MemAvailable``), or None if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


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


_LARGE = ", ".join(f"{k} ({p} with {n:,} robots)" for k, (p, n) in LARGE_TEAMS.items())
_SIM_HELP = (
    "Run a preset (S1-S4, E1-E8) with the whole team in process.\n\n"
    "Teams at any size: with another --robots than the paper's, the preset's shape grows "
    "(never shrinks) so that neighbouring slots stay as far apart as in the paper's team, "
    f"and at least two footprint radii plus {SLOT_MARGIN:g} m apart; the square of random "
    "starts grows in proportion, and so do the shape's time constants, so that slots move "
    "at the paper's speeds (the duration stays the preset's). A team whose slots would "
    "overlap is refused; so is a run whose log would not fit in memory.\n\n"
    f"Large-team presets: {_LARGE}.")
_SPACING_HELP = ("Slots of a team of another size than the paper's: auto (grow the shape "
                 "with the team), paper (the paper's shape at any size; refused where slots "
                 "overlap) or the smallest neighbouring-slot distance in m, e.g. 0.8.")


def register(app: typer.Typer) -> None:
    """Attach ``sim`` and ``report`` to ``app``."""

    @app.command("sim", help=_SIM_HELP)
    def sim(
        scenario: Annotated[str, typer.Argument(
            help=f"Preset: {', '.join(SCENARIOS)}; a paper reading: {', '.join(READINGS)} "
                 f"(docs/results.md); or a large team: {', '.join(LARGE_TEAMS)}.")],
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
        controller: Annotated[str, typer.Option(help=CONTROLLER_HELP)] = "default",
        log: Annotated[str, typer.Option(
            "--log", help="Log format: csv (one file per robot), parquet (one columnar file "
                          "written as the run goes; summary and figures streamed from it) or "
                          "auto (parquet above 400 robots).")] = "auto",
        jit: Annotated[bool, typer.Option(
            "--jit", help="Compiled team kernel (numba, the 'jit' extra; same as SWARM_JIT=1). "
                          "The first run compiles for ~10 s, later runs load the cache.")] = False,
        spacing: Annotated[str, typer.Option(help=_SPACING_HELP)] = "auto",
    ) -> None:
        """Run a preset with the whole team in process (help: _SIM_HELP)."""
        console = Console()
        try:
            if jit:
                if not jit_backend.available():
                    raise _BadInputError("--jit needs numba: pip install 'nsb-swarm[jit]'")
                os.environ["SWARM_JIT"] = "1"
            config = _config(scenario, robots=robots, duration=duration, dt=dt, seed=seed,
                             gains=gains, composition=composition, heading=heading, out=out,
                             quiet=quiet, figures=not no_figures, rulebase=rulebase,
                             backends=backend, param=param, force=force,
                             controller=controller, spacing=spacing, log_format=log)
            summary = run_sim(config, console=console)
        except _BadInputError as exc:
            fail("swarm sim", str(exc))
        if not quiet:
            _print_report([report_rows(summary, str(config.out))], markdown=False,
                          console=console)
            sep, demand = summary["min_separation_m"], summary["min_slot_spacing_m"]
            grown = (f"; shape grown x{config.team_scale:.4g} for the team"
                     if config.team_scale != 1.0 else "")
            console.print(f"min separation {_fmt(sep, digits=3)} m; smallest slot spacing the "
                          f"shape demands {_fmt(demand, digits=3)} m{grown}", highlight=False)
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
        warn = Console(stderr=True, highlight=False, soft_wrap=True)
        for d in dirs:
            try:
                summary = read_summary(d)
                runs.append(report_rows(summary, str(d)))
                why = paper_mismatch(summary)
                if why is not None:
                    warn.print(f"swarm report: warning: {d}: {why}", markup=False)
            except ValueError as exc:
                fail("swarm report", str(exc))
            except (KeyError, TypeError, AttributeError) as exc:
                fail("swarm report", f"{d}: malformed summary.json ({type(exc).__name__}: {exc})")
        _print_report(runs, markdown=markdown, console=Console())
