"""The content of a run's ``summary.json``: Table 1 figures and safety counts.

Pure: it turns a :class:`~world_sim.engine.TeamLog` (or the streamed reductions of a large
run, :class:`~world_sim.runstats.RunStats`) into a JSON-ready dict and compares it with the
paper's Table 1. Writing the file is :mod:`world_sim.rundir`'s job.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import numpy as np

from swarm_agent.core import (
    PAPER_TABLE1,
    TABLE1_KEYS,
    ControllerParams,
    RobotParams,
    Scenario,
    min_slot_spacing,
    shape_state,
    team_table1,
)

from .backends import BackendAssignment
from .engine import TeamLog
from .runstats import ACTIVITY_THRESHOLD, RunStats

__all__ = ["ACTIVITY_THRESHOLD", "SUMMARY_VERSION", "paper_comparison", "summarize"]

#: Bumped when a key of the summary changes meaning.
SUMMARY_VERSION = 1

#: Keys of Table 1 for which ``paper_comparison`` also gives a percentage difference.
_PCT_KEYS = ("travelled_mm", "abs_error_mm")


def _num(x: float) -> float | None:
    """Return a JSON-safe number: non-finite values (inf, NaN) become None."""
    x = float(x)
    return x if math.isfinite(x) else None


def _nums(a: np.ndarray) -> list[float | None]:
    """:func:`_num` of each value of ``a``: one list of Python floats, None where not finite."""
    a = np.asarray(a, dtype=float)
    out: list[float | None] = a.tolist()
    for i in np.flatnonzero(~np.isfinite(a)).tolist():
        out[i] = None
    return out


def _slot_spacing(scenario: Scenario, robots: int, t: np.ndarray) -> float:
    """Smallest neighbouring-slot distance the schedule demands, sampled about every 1 s."""
    if robots < 2 or t.size == 0:
        return math.inf
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    stride = max(1, round(1.0 / dt))
    # sorted(set()) as np.unique, which imports numpy.ma (0.1 s of a command's start-up)
    times = sorted(set(np.append(t[::stride], t[-1]).tolist()))
    return min(min_slot_spacing(shape_state(scenario.schedule, float(s)), robots) for s in times)


def summarize(
    log: TeamLog | RunStats,
    *,
    scenario: Scenario,
    robots: int,
    duration: float,
    dt: float,
    seed: int,
    params: ControllerParams,
    robot: RobotParams,
    code_version: str = "unknown",
    extra: dict[str, Any] | None = None,
    backends: BackendAssignment | None = None,
) -> dict[str, Any]:
    """Build the content of ``summary.json`` from a run's log.

    Parameters
    ----------
    log : TeamLog or RunStats
        The run, ``T`` samples of ``n = robots`` robots, in memory or as the reductions
        streamed over its chunks (the same numbers, bit for bit).
    scenario : Scenario
        The preset that was run (its schedule gives the slot spacing).
    robots : int
        Team size.
    duration, dt : float
        Length of the run and control period, s.
    seed : int
        Seed of the random start.
    params, robot : ControllerParams, RobotParams
        Settings of the run, recorded with :func:`dataclasses.asdict`.
    code_version : str
        Package version and ``git describe`` (see :func:`world_sim.rundir.code_version`).
    extra : dict, optional
        More JSON-ready keys, merged last (they may not replace a computed key).
    backends : BackendAssignment, optional
        The robots' backends. Robots on a hardware backend (anything but ``ideal``) are the
        run's real robots; without any, the preset's ``hardware`` robots are.

    Returns
    -------
    dict
        JSON-ready: non-finite numbers are stored as ``None``. ``table1`` holds the team
        averages under :data:`~swarm_agent.core.TABLE1_KEYS` and ``per_robot`` the lists they
        average. ``table1_hardware`` (E runs) averages over the real robots, as the paper's
        E rows do, and ``table1_simulated`` over the others; ``table1_hardware_odometry`` is
        the same row from the poses the robots reported (the paper's E data were "collected
        directly from the robots"). ``saturation_events`` counts saturated (robot, step) samples,
        ``collisions`` the distinct robot pairs whose footprints overlapped.

    Raises
    ------
    ValueError
        If the log does not hold ``robots`` robots, or ``extra`` repeats a computed key.
    """
    stats = log if isinstance(log, RunStats) else RunStats.from_log(log)
    if stats.n != robots:
        raise ValueError(f"log holds {stats.n} robots, expected {robots}")
    per = stats.per_robot()
    t = np.asarray(stats.t)
    out: dict[str, Any] = {
        "summary_version": SUMMARY_VERSION,
        "scenario": scenario.name,
        "description": scenario.description,
        "robots": int(robots),
        "duration_s": float(duration),
        "dt_s": float(dt),
        "samples": int(stats.samples),
        "seed": int(seed),
        "table1": {k: _num(v) for k, v in team_table1(per).items()},
        "per_robot": {k: _nums(per[k]) for k in TABLE1_KEYS},
    }
    real = backends.non_ideal() if backends is not None else []
    hw = real or [i for i in scenario.hardware if i < robots]
    if hw:
        out["hardware_robots"] = hw
        out["table1_hardware"] = {k: _num(v) for k, v in team_table1(per, np.array(hw)).items()}
        sim = [i for i in range(robots) if i not in hw]
        if sim:
            out["simulated_robots"] = sim
            out["table1_simulated"] = {k: _num(v)
                                       for k, v in team_table1(per, np.array(sim)).items()}
        per_odo = stats.per_robot_reported()
        if per_odo is not None:
            out["table1_hardware_odometry"] = {
                k: _num(v) for k, v in team_table1(per_odo, np.array(hw)).items()}
    if backends is not None:
        out["backends"] = backends.describe()
    pairs = sorted(stats.overlap_pairs)
    counts, cells = stats.counts, stats.samples * stats.n
    out.update(
        saturation_events=counts["saturated"],
        gain_bound_events=counts["gain_bounded"] if stats.gain_bound else None,
        max_wheel_speed_mm_s=_num(stats.max_wheel * 1e3),
        max_applied_wheel_speed_mm_s=_num(stats.max_applied * 1e3),
        min_separation_m=_num(stats.min_separation),
        collisions=len(pairs),
        collision_pairs=[[int(i), int(j)] for i, j in pairs],
        min_slot_spacing_m=_num(_slot_spacing(scenario, robots, t)),
        task_activity={k: counts[k] / cells for k in ("task1", "task2", "task3")},
        params={"controller": asdict(params), "robot": asdict(robot)},
        schedule=scenario.schedule.to_dict(),
        code_version=code_version,
    )
    if scenario.paper_row in PAPER_TABLE1:
        out["paper_table1"] = dict(zip(TABLE1_KEYS, PAPER_TABLE1[scenario.paper_row], strict=True))
    if extra:
        clash = sorted(set(extra) & set(out))
        if clash:
            raise ValueError(f"extra keys {clash} would replace computed summary keys")
        out.update(extra)
    return out


def paper_comparison(summary: dict[str, Any]) -> dict[str, Any]:
    """Compare a summary's Table 1 row with the paper's.

    Parameters
    ----------
    summary : dict
        Content of ``summary.json``.

    Returns
    -------
    dict
        ``label`` (which robots were averaged), ``run`` (dict of Table 1 keys to values),
        ``paper`` (the paper's row, or None), ``diff`` (run - paper, or None) and
        ``diff_pct`` (percent difference for travelled distance and absolute error).
        E runs compare ``table1_hardware`` (the paper's E rows average the real robots);
        ``simulated`` and ``odometry`` hold ``table1_simulated`` and
        ``table1_hardware_odometry`` (or None).
    """
    hw = summary.get("table1_hardware")
    run: dict[str, float | None] = dict(hw if hw else summary["table1"])
    label = "hardware robots" if hw else "all robots"
    paper = summary.get("paper_table1")
    more = {"simulated": summary.get("table1_simulated"),
            "odometry": summary.get("table1_hardware_odometry")}
    if paper is None:
        return {"label": label, "run": run, "paper": None, "diff": None, "diff_pct": None, **more}
    diff: dict[str, float | None] = {}
    pct: dict[str, float | None] = {}
    for k in TABLE1_KEYS:
        r, p = run.get(k), paper[k]
        diff[k] = None if r is None else r - p
        if k in _PCT_KEYS:
            pct[k] = None if r is None or p == 0 else 100.0 * (r - p) / abs(p)
    return {"label": label, "run": run, "paper": dict(paper), "diff": diff, "diff_pct": pct,
            **more}
