"""The run settings ``swarm sim`` and ``swarm run`` share: their flags, checked.

:func:`sim_config` turns the flags into a :class:`world_sim.local_run.SimConfig`, or raises
:class:`BadInputError` with one line that names the flag (the command exits 2 with it).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Iterable
from datetime import datetime
from importlib import resources
from pathlib import Path
from typing import Any

from swarm_agent import rulebase_io  # its attributes read at call time, as a test patches them
from swarm_agent.core import (
    COMPOSITIONS,
    GAIN_MODES,
    READINGS,
    SCENARIOS,
    ControllerParams,
    RobotParams,
    RuleBase,
    Scenario,
    get_scenario,
)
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
from world_sim.local_run import LOG_FORMATS, SimConfig, check_memory

__all__ = ["CONTROLLER_HELP", "BadInputError", "parse_params", "sim_config"]


class BadInputError(Exception):
    """A user error: reported as one line, exit code 2."""


CONTROLLER_HELP = ("default (this project's controller) or paper (the paper's method: every "
                   "departure switched off, docs/interpretation.md); --param, --heading, "
                   "--gains and --composition apply on top.")


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise BadInputError(f"--{name} must be one of {', '.join(allowed)}; got {value!r}")
    return value


def _rulebase(gains: str, path: Path | None) -> RuleBase | None:
    if gains != "fuzzy":
        if path is not None:
            raise BadInputError(f"--rulebase applies to --gains fuzzy only, not --gains {gains}")
        return None
    if path is None:
        shipped = resources.files("swarm_agent.core").joinpath("data", rulebase_io.DEFAULT_RULEBASE)
        if not shipped.is_file():
            raise BadInputError(
                f"the shipped fuzzy rule base swarm_agent/core/data/{rulebase_io.DEFAULT_RULEBASE} is "
                "missing; regenerate it with `swarm fuzzy identify`, pass --rulebase FILE, "
                "or use --gains fixed")
    try:
        return rulebase_io.load_rulebase(path)
    except ValueError as exc:
        raise BadInputError(f"{exc} (--rulebase needs a JSON rule base file)") from None


def _writable_dir(out: Path, *, force: bool = False) -> Path:
    if not force:
        from world_sim.rundir import existing_run

        found = existing_run(out)
        if found:
            raise BadInputError(f"--out {out} already holds a run ({found}); pass --force to "
                                 "overwrite it, or choose another directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        why = exc.strerror or exc
        raise BadInputError(f"--out {out} is not a writable directory ({why})") from None
    return out


def parse_params(items: Iterable[str]) -> dict[str, Any]:
    """Parse ``NAME=VALUE`` controller settings (``--param``) into ControllerParams fields.

    Raises
    ------
    BadInputError
        For an item without ``=``, an unknown field or a value of the wrong type.
    """
    fields = {f.name: f for f in dataclasses.fields(ControllerParams)}
    out: dict[str, Any] = {}
    for item in items:
        name, eq, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not eq:
            raise BadInputError(f"--param expects NAME=VALUE, got {item!r}")
        if name not in fields:
            raise BadInputError(f"--param: unknown controller setting {name!r}; known: "
                                 f"{', '.join(sorted(fields))}")
        default = getattr(ControllerParams(), name)
        if isinstance(default, bool):
            word = text.strip().lower()
            if word not in ("true", "false", "1", "0", "on", "off"):
                raise BadInputError(f"--param {name} needs true or false, got {text!r}")
            out[name] = word in ("true", "1", "on")
            continue
        if isinstance(default, str):
            out[name] = text.strip()
            continue
        try:
            value = float(text)
        except ValueError:
            raise BadInputError(f"--param {name} needs a number, got {text!r}") from None
        out[name] = value
    return out


def _scaled(sc: Scenario, n: int, spacing: str, robot: RobotParams) -> tuple[Scenario, float]:
    """The preset scaled for ``n`` robots by the ``--spacing`` rule, and the factor.

    Raises
    ------
    BadInputError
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
            raise BadInputError(f"--spacing must be auto, paper or a distance in metres; got "
                                 f"{spacing!r}") from None
        if not (math.isfinite(want) and want > contact):
            raise BadInputError(f"--spacing must be more than two footprint radii ({contact:g} "
                                 f"m) so that slots do not overlap; got {spacing!r}")
    factor = 1.0 if want is not None and math.isnan(want) else team_scale(
        sc, n, radius=robot.radius, spacing=want)
    try:
        scaled = scale_scenario(sc, factor)
    except ValueError as exc:
        raise BadInputError(f"--robots {n}: {sc.name} would have to grow x{factor:.4g} to keep "
                             f"its slots apart, beyond the shape's bounds ({exc}); use fewer "
                             "--robots") from None
    if (factor, n) != (1.0, sc.robots):  # the paper's own presets run as the paper ran them
        gap = slot_clearance(scaled.schedule, n)
        if gap < contact:
            raise BadInputError(
                f"--robots {n}: {sc.name}'s slots would be {gap:.3g} m apart, closer than two "
                f"footprint radii ({contact:g} m), so robots would overlap; use --spacing auto "
                f"or --spacing {contact + SLOT_MARGIN:g}")
    return scaled, factor


def sim_config(
    scenario: str, *, robots: int | None, duration: float | None, dt: float, seed: int,
    gains: str, composition: str, heading: str | None, out: Path | None, quiet: bool,
    figures: bool, rulebase: Path | None, backends: list[str] | None = None,
    param: list[str] | None = None, force: bool = False, controller: str = "default",
    spacing: str = "auto", log_format: str = "auto", max_robots: int = MAX_SIM_ROBOTS,
) -> SimConfig:
    """Check ``swarm sim``'s (and ``swarm run``'s) flags into a :class:`SimConfig`.

    Creates the run directory (``out``, or ``runs/<scenario>-<timestamp>``) and checks that
    it is writable, that the run's log fits in memory and that the extras it needs are
    installed.

    Raises
    ------
    BadInputError
        One line naming the flag at fault and what it allows.
    """
    team = large_team(scenario)
    try:
        sc = team[0] if team is not None else get_scenario(scenario)
    except ValueError:
        known = ", ".join([*SCENARIOS, *LARGE_TEAMS])
        raise BadInputError(f"unknown scenario {scenario!r}; choose one of {known} or a "
                             f"paper reading: {', '.join(READINGS)}") from None
    n = (team[1] if team is not None else sc.robots) if robots is None else robots
    try:
        check_team_size(n, hi=max_robots)  # swarm run: the bus's bound
    except ValueError as exc:
        raise BadInputError(str(exc)) from None
    paper = sc
    sc, factor = _scaled(paper, n, spacing, RobotParams())
    length = sc.duration if duration is None else duration
    if not (math.isfinite(length) and length > 0.0):
        raise BadInputError(f"--duration must be a positive number of seconds; got {length}")
    if not (math.isfinite(dt) and 0.0 < dt <= length):
        raise BadInputError(f"--dt must be a positive number of seconds, at most --duration "
                             f"({length:g}); got {dt}")
    if seed < 0:
        raise BadInputError(f"--seed must be an integer >= 0; got {seed}")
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
        raise BadInputError(str(exc)) from None
    rb = _rulebase(gains, rulebase)
    source = None if rb is None else str(rulebase or "shipped swarm_agent/core/data")
    from world_sim.backends import default_specs, parse_backends

    whole = [paper.backend] if paper.backend else []  # a reading's backend holds for any size
    specs = tuple(default_specs(sc) if n == paper.robots else whole) + tuple(backends or ())
    try:
        assignment = parse_backends(specs, n)
    except ValueError as exc:
        raise BadInputError(f"--backend: {exc}") from None
    _choice("log", log_format, LOG_FORMATS)
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    target = Path("runs") / f"{sc.name}-{stamp}" if out is None else out
    config = SimConfig(scenario=sc, robots=n, duration=length, dt=dt, seed=seed, params=params,
                       rulebase=rb, rulebase_source=source,
                       out=_writable_dir(target, force=force),
                       figures=figures, progress=not quiet, backends=specs, team_scale=factor,
                       log_format=log_format)
    try:
        check_memory(config, reported=bool(assignment.non_ideal()))
    except ValueError as exc:
        raise BadInputError(f"{exc}; shorten --duration or use fewer --robots") from None
    if config.columnar:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise BadInputError(f"a run of {n} robots writes a Parquet log, which needs "
                                 "pyarrow: pip install 'nsb-swarm[logs]' (or --log csv)") from None
    return config
