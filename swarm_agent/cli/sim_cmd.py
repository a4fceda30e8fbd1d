"""``swarm sim`` (run a preset in process) and ``swarm report`` (Table 1 against the paper).

Both commands parse their arguments (checked by :mod:`.sim_settings`), then call
:func:`world_sim.local_run.run_in_process` or :func:`world_sim.report.report_rows`. Bad
input exits with code 2 and one line on stderr that says what is wrong and what is
allowed; it never shows a traceback.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from swarm_agent.core import (
    COMPOSITIONS,
    GAIN_MODES,
    READINGS,
    SCENARIOS,
    TABLE1_KEYS,
    ControllerParams,
    RobotParams,
)
from swarm_agent.core import jit as jit_backend
from swarm_agent.core.params import HEADING_MODES
from swarm_agent.core.scaling import LARGE_TEAMS, SLOT_MARGIN
from swarm_agent.entrypoint import fail
from world_sim.local_run import SimConfig, run_in_process
from world_sim.report import EXTRA_HEADINGS as _EXTRA_HEADINGS
from world_sim.report import HEADINGS as _HEADINGS
from world_sim.report import fmt as _fmt
from world_sim.report import markdown_table, paper_mismatch, report_rows

from .sim_settings import CONTROLLER_HELP, BadInputError, sim_config

__all__ = ["register", "run_sim"]


def run_sim(config: SimConfig, *, console: Console) -> dict[str, Any]:
    """Run a preset in process with a progress bar (:func:`world_sim.local_run.run_in_process`).

    Raises
    ------
    BadInputError
        If the start cannot be placed (too many robots for a random start) or a backend
        cannot be built.
    """
    from world_sim.backends import BackendTeam, parse_backends
    from world_sim.step import initial_poses

    robot = RobotParams()
    c = config
    try:
        q0 = initial_poses(c.scenario, c.robots, seed=c.seed, robot=robot)
    except ValueError as exc:
        raise BadInputError(f"{exc}; use fewer --robots") from None
    assignment = parse_backends(c.backends, c.robots)
    try:
        team = BackendTeam(assignment, robot=robot, seed=c.seed)
    except ValueError as exc:
        raise BadInputError(f"--backend: {exc}") from None
    if not c.progress:  # --quiet: no bar, and no import of rich's progress (9 ms)
        return run_in_process(c, q0=q0, team=team, assignment=assignment, robot=robot)
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description}"), BarColumn(),
               TextColumn("{task.percentage:>5.1f}%"), TimeElapsedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task(f"{c.scenario.name} x{c.robots}", total=c.samples)

        def tick(step: int, total: int) -> None:
            if step % 25 == 0 or step == total:
                bar.update(task, completed=step)

        return run_in_process(
            c, q0=q0, team=team, assignment=assignment, robot=robot, progress=tick,
            writing=lambda: bar.update(task, description="writing the run directory"))


_HEADING_HELP = (f"sigma2 heading: {' or '.join(HEADING_MODES)} "
                 f"(default: {ControllerParams().heading_mode}).")
_BACKEND_HELP = ("Robots' backend, repeatable: KIND or IDS=KIND[:opt=value,...], e.g. "
                 "--backend 0-2=pioneer:tracker_period=0.1 (ideal, pioneer, mujoco; E1-E8 put their "
                 "hardware robots on pioneer by default).")


def _render(run_dir: Path) -> None:
    """``python -m world_sim.render RUN_DIR`` in a child: MUJOCO_GL must be set before mujoco loads."""
    import subprocess
    import sys

    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run([sys.executable, "-m", "world_sim.render", str(run_dir)], env=env,
                          capture_output=True, text=True, timeout=3600, check=False)
    if done.returncode != 0:
        lines = (done.stderr.strip() or f"exit {done.returncode}").splitlines()
        fail("swarm sim", f"the run is in {run_dir}, its render failed: {lines[-1]}")


def _print_report(runs: list[list[list[str]]], *, markdown: bool, console: Console) -> None:
    """Print the rows of :func:`report_rows` for several runs.

    Markdown gets one wide table (a line per row); the terminal gets one narrow table per
    run, with the quantities down the side, so that it fits 80 columns.
    """
    from rich.table import Table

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
        render: Annotated[bool, typer.Option(
            "--render", help="Also render the run offscreen with MuJoCo (the 'physics' extra and "
                             "EGL) to formation-mujoco.gif in the run directory.")] = False,
    ) -> None:
        """Run a preset with the whole team in process (help: _SIM_HELP)."""
        console = Console()
        try:
            if jit:
                if not jit_backend.available():
                    raise BadInputError("--jit needs numba: pip install 'nsb-swarm[jit]'")
                os.environ["SWARM_JIT"] = "1"
            config = sim_config(scenario, robots=robots, duration=duration, dt=dt, seed=seed,
                             gains=gains, composition=composition, heading=heading, out=out,
                             quiet=quiet, figures=not no_figures, rulebase=rulebase,
                             backends=backend, param=param, force=force,
                             controller=controller, spacing=spacing, log_format=log)
            summary = run_sim(config, console=console)
        except BadInputError as exc:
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
        if render:
            _render(config.out)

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
