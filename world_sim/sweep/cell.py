"""One cell of a sweep, run in process on a worker: settings in, a JSON-ready row out."""

from __future__ import annotations

import os
import platform
import time
import traceback
from typing import Any

from swarm_agent.core import TABLE1_KEYS, RobotParams, get_scenario
from swarm_agent.rulebase_io import load_rulebase
from world_sim import engine  # engine.simulate read at call time (a test patches it)
from world_sim.backends import BackendTeam, default_specs, parse_backends
from world_sim.summary import paper_comparison, summarize

from .spec import Cell

__all__ = ["RESULT_KEYS", "run_cell"]

#: Figures of a finished cell besides Table 1's (keys of ``summary.json``).
RESULT_KEYS = ("saturation_events", "gain_bound_events", "min_separation_m", "collisions",
               "max_wheel_speed_mm_s", "min_slot_spacing_m")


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
    sc = get_scenario(cell.scenario)
    params = cell.controller_params()
    robot = RobotParams()
    rulebase = load_rulebase() if params.gains == "fuzzy" else None
    specs = default_specs(sc) if cell.robots == sc.robots else []
    assignment = parse_backends(specs, cell.robots)
    team = BackendTeam(assignment, robot=robot, seed=cell.seed)
    q0 = engine.initial_poses(sc, cell.robots, seed=cell.seed, robot=robot)
    log = engine.simulate(sc, robots=cell.robots, duration=cell.duration, dt=cell.dt, seed=cell.seed,
                          params=params, robot=robot, rulebase=rulebase, q0=q0, backends=team)
    summary = summarize(log, scenario=sc, robots=cell.robots, duration=cell.duration, dt=cell.dt,
                        seed=cell.seed, params=params, robot=robot, backends=assignment)

    row = dict(paper_comparison(summary)["run"])  # hardware robots' row for E runs, as swarm report
    out = {k: row.get(k) for k in TABLE1_KEYS}
    out.update({k: summary.get(k) for k in RESULT_KEYS})
    return out
