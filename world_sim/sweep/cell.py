"""One cell of a sweep, run in process on a worker: settings in, a JSON-ready row out."""

from __future__ import annotations

import math
import os
import platform
import time
import traceback
from dataclasses import replace
from typing import Any

import numpy as np

from swarm_agent.core import TABLE1_KEYS, RobotParams, Scenario, get_scenario
from swarm_agent.core.scaling import scale_scenario, team_scale
from swarm_agent.rulebase_io import load_rulebase
from world_sim import engine  # engine.simulate read at call time (a test patches it)
from world_sim.backends import BackendTeam, default_specs, parse_backends
from world_sim.impair import Impairments
from world_sim.summary import paper_comparison, summarize

from .spec import Cell

__all__ = ["CONVERGED_MM", "CONVERGE_KEYS", "RESULT_KEYS", "converge_time", "converged",
           "run_cell", "scenario_of"]

#: Figures of a finished cell besides Table 1's (keys of ``summary.json``).
RESULT_KEYS = ("saturation_events", "gain_bound_events", "min_separation_m", "collisions",
               "max_wheel_speed_mm_s", "min_slot_spacing_m")

#: Issue 28's acceptance of one run, and the time to converge (:func:`converged`).
CONVERGE_KEYS = ("worst_robot_abs_error_mm", "converged", "converge_time_s",
                 "abs_error_odometry_mm")

#: Team error (mean distance to the slot) under which a run counts as converged, mm.
CONVERGED_MM = 10.0


def converged(row: dict[str, Any]) -> bool:
    """Issue 28's acceptance of one row.

    Table 1 abs error < 10 mm, every robot's < 50 mm, 0 saturation events, 0 collisions and
    a minimum separation of at least 0.50 m.
    """
    try:
        return bool(row["abs_error_mm"] < CONVERGED_MM and row["worst_robot_abs_error_mm"] < 50.0
                    and row["saturation_events"] == 0 and row["collisions"] == 0
                    and row["min_separation_m"] >= 0.5)
    except (KeyError, TypeError):
        return False


def converge_time(t: np.ndarray, err_mm: np.ndarray, threshold: float = CONVERGED_MM) -> float:
    """First time from which the team error stays below ``threshold`` to the end.

    NaN if the last sample is not below it.
    """
    below = err_mm < threshold
    if below.size == 0 or not below[-1]:
        return math.nan
    above = np.flatnonzero(~below)
    return float(t[0] if above.size == 0 else t[above[-1] + 1])


def scenario_of(cell: Cell) -> Scenario:
    """The cell's preset with its start, and its shape grown for another team size.

    Under ``spacing = "auto"`` the shape grows as ``swarm sim --spacing auto`` grows it.
    """
    sc = get_scenario(cell.scenario)
    if cell.start == "random":
        sc = replace(sc, start="random")
    elif cell.start == "random_heading":
        sc = replace(sc, start="slots", start_heading="random")
    if cell.spacing == "auto" and cell.robots != sc.robots:
        sc = scale_scenario(sc, team_scale(sc, cell.robots, radius=RobotParams().radius))
    return sc


def run_cell(settings: dict[str, Any]) -> dict[str, Any]:
    """Run one cell as ``swarm sim`` would, without writing a run directory.

    Parameters
    ----------
    settings : dict
        :meth:`Cell.to_dict` of the cell.

    Returns
    -------
    dict
        ``key``, ``status`` (``"ok"`` or ``"failed"``), ``error`` (one line, or None),
        ``wall_s``, ``worker`` (host and pid), the Table 1 keys and :data:`RESULT_KEYS`.
        A failure inside the run is caught and returned as ``status = "failed"``, so that
        one bad cell never ends a sweep.
    """
    cell = Cell.from_dict(settings)
    row: dict[str, Any] = {"key": cell.key, "status": "ok", "error": None,
                           "worker": f"{platform.node()}:{os.getpid()}"}
    t0 = time.perf_counter()
    try:
        row.update(_run(cell))
    except Exception as exc:  # a failed cell is a result; the sweep goes on
        last = traceback.extract_tb(exc.__traceback__)[-1:]
        where = f" at {last[0].filename.rsplit('/', 1)[-1]}:{last[0].lineno}" if last else ""
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}{where}")
    row["wall_s"] = time.perf_counter() - t0
    return row


def _run(cell: Cell) -> dict[str, Any]:
    if cell.jit:
        os.environ["SWARM_JIT"] = "1"
    else:
        os.environ.pop("SWARM_JIT", None)
    sc = scenario_of(cell)
    params = cell.controller_params()
    robot = RobotParams()
    rulebase = load_rulebase() if params.gains == "fuzzy" else None
    specs = default_specs(sc) if cell.robots == sc.robots else []
    if cell.backend:  # every robot on it, then the preset's hardware robots, as a reading's
        specs = [cell.backend, *default_specs(replace(sc, backend=""))]
    assignment = parse_backends(specs, cell.robots)
    team = BackendTeam(assignment, robot=robot, seed=cell.seed)
    q0 = engine.initial_poses(sc, cell.robots, seed=cell.seed, robot=robot)
    imp = Impairments.from_dict(cell.impair) if cell.impair else None
    log = engine.simulate(sc, robots=cell.robots, duration=cell.duration, dt=cell.dt, seed=cell.seed,
                          params=params, robot=robot, rulebase=rulebase, q0=q0, backends=team,
                          impairments=imp)
    summary = summarize(log, scenario=sc, robots=cell.robots, duration=cell.duration, dt=cell.dt,
                        seed=cell.seed, params=params, robot=robot, backends=assignment)

    row = dict(paper_comparison(summary)["run"])  # hardware robots' row for E runs, as swarm report
    out = {k: row.get(k) for k in TABLE1_KEYS}
    out.update({k: summary.get(k) for k in RESULT_KEYS})
    err = np.hypot(*(log.q[:, :, :2] - log.q_d[:, :, :2]).transpose(2, 0, 1)) * 1000.0
    out["worst_robot_abs_error_mm"] = max(summary["per_robot"]["abs_error_mm"])
    out["converged"] = converged(out)
    tc = converge_time(np.asarray(log.t), err.mean(axis=1))
    out["converge_time_s"] = None if math.isnan(tc) else tc  # JSON has no NaN
    rep = getattr(log, "q_reported", None)  # a backend's believed poses (odometry)
    out["abs_error_odometry_mm"] = (None if rep is None else float(
        np.hypot(*(rep[-1, :, :2] - log.q_d[-1, :, :2]).T).mean() * 1000.0))
    return out
