"""Every figure and table of the paper, and of docs/results.md, from one call.

:func:`generate` runs the fixed, seeded list of in-process simulations behind
docs/results.md (:data:`RUNS`), writes their run directories, copies the paper's figures
(Figs. 4-8 from S2, Figs. 9-13 from E6) under their figure numbers, and writes every table
as markdown (``tables.md``) and JSON (``tables.json``). Each table carries an id
(:data:`TABLES`); docs/results.md marks the same tables with ``<!-- paper:ID -->``, and the
slow tier compares the two cell by cell, so the docs cannot drift from the code.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm_agent.core import PAPER_TABLE1, TABLE1_KEYS, ControllerParams, RobotParams, get_scenario
from swarm_agent.rulebase_io import load_rulebase

from .backends import BackendTeam, default_specs, parse_backends
from .engine import initial_poses, simulate
from .report import EXTRA_HEADINGS, HEADINGS, fmt, markdown_table, report_rows
from .rundir import code_version, write_run_dir
from .summary import summarize

__all__ = ["FIGURES", "RUNS", "TABLES", "RunSpec", "generate", "parse_markdown_tables",
           "render_tables"]

#: The four S1 variants of docs/results.md, from the paper's controller to the default.
#: The first four have issue 28's six switches off (the law of 2026-12-17, aea3b5d).
_NO_DEADLOCK: dict[str, Any] = {"deadlock_turn": 0.0, "approach_gain": 0.0, "headway_cap": False,
                                "detour_moving_side": False, "deadlock_commit": False,
                                "reach_period": 0.0}
S1_VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("paper's controller (no escape, no barrier, TS gains alone)",
     {"detour_clearance": 0.0, "barrier_rate": 0.0, "gain_bound": False, **_NO_DEADLOCK}),
    ("+ escape", {"barrier_rate": 0.0, "gain_bound": False, **_NO_DEADLOCK}),
    ("+ escape + barrier", {"gain_bound": False, **_NO_DEADLOCK}),
    ("+ escape + barrier + gain bound", dict(_NO_DEADLOCK)),
    ("+ issue 28's deadlock resolution (default)", {}),
)
S1_SEEDS = (0, 1, 2, 3)

#: The gain settings of the gains ablation.
GAIN_VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("fuzzy + bound (default)", {}),
    ("fuzzy alone (`gain_bound=false`, the paper)", {"gain_bound": False}),
    ("fixed (lambda = 1) + bound", {"gains": "fixed"}),
    ("fixed alone (pure clipping by the guard)", {"gains": "fixed", "gain_bound": False}),
    ("oracle (the teacher)", {"gains": "oracle"}),
)
COMPOSITIONS = ("paper", "soft", "position_first")

#: The paper's handling of the heading at the slot: the bearing wrapped to [-pi, pi), no
#: dead band (docs/interpretation.md, "Heading near the slot").
PAPER_HEADING: dict[str, Any] = {"heading_mode": "bearing", "heading_deadband": 0.0}

#: Rows of the readings table: (label, scenario or reading, controller settings).
READING_ROWS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("default", "S1", {}),
    ("default", "S2", {}),
    ("paper heading", "S2", PAPER_HEADING),
    ("random start headings", "S2-paper-start", {}),
    ("random start headings, paper heading", "S2-paper-start", PAPER_HEADING),
    ("Pioneer emulator, paper heading", "S2-paper-pioneer", PAPER_HEADING),
    ("default", "S3", {}),
    ("random start headings, paper heading", "S3-paper-start", PAPER_HEADING),
    ("default", "S4", {}),
    ("turning star", "S4-paper-turning", {}),
    ("turning star, paper heading", "S4-paper-turning", PAPER_HEADING),
)


@dataclass(frozen=True)
class RunSpec:
    """One in-process run: a preset (or reading), a seed and controller settings.

    Attributes
    ----------
    key : str
        Unique name; also the run directory under ``DIR/runs``.
    scenario : str
        Preset or reading name (:func:`swarm_agent.core.get_scenario`).
    seed : int
        Seed of random starts and backends.
    params : tuple of (str, value)
        :class:`~swarm_agent.core.ControllerParams` fields that differ from the defaults.
    figures : bool
        Draw the run's figures (the paper's figures come from such runs).
    robots, duration : int and float, optional
        Team size and run length; default the preset's (every run of :data:`RUNS`).
    """

    key: str
    scenario: str
    seed: int = 0
    params: tuple[tuple[str, Any], ...] = ()
    figures: bool = False
    robots: int | None = None
    duration: float | None = None


def _key(scenario: str, seed: int, params: dict[str, Any]) -> str:
    tail = "".join(f"_{k}={v}" for k, v in sorted(params.items()))
    return f"{scenario}-s{seed}{tail}"


def _spec(scenario: str, seed: int = 0, params: dict[str, Any] | None = None,
          figures: bool = False) -> RunSpec:
    p = dict(params or {})
    return RunSpec(_key(scenario, seed, p), scenario, seed, tuple(sorted(p.items())), figures)


def _all_runs() -> tuple[RunSpec, ...]:
    specs: dict[str, RunSpec] = {}

    def add(spec: RunSpec) -> None:
        old = specs.get(spec.key)
        specs[spec.key] = spec if old is None or spec.figures else old

    for name in ("S1", "S2", "S3", "S4"):
        add(_spec(name, figures=name == "S2"))
    for _, p in S1_VARIANTS:
        for seed in S1_SEEDS:
            add(_spec("S1", seed, p))
    for name in ("S1", "S2", "S3"):
        for _, p in GAIN_VARIANTS:
            add(_spec(name, 0, p))
    for name in ("S2", "S3"):
        for comp in COMPOSITIONS:
            add(_spec(name, 0, {} if comp == "paper" else {"composition": comp}))
    for e in range(1, 9):
        add(_spec(f"E{e}", figures=e == 6))
    for _, name, p in READING_ROWS:
        add(_spec(name, 0, p))
    return tuple(specs.values())


#: Every run behind docs/results.md.
RUNS: tuple[RunSpec, ...] = _all_runs()

#: Ids of the tables, in the order of docs/results.md.
TABLES = ("table1", "s1-variants", "ablation-gains", "ablation-composition", "experiments",
          "readings")

#: The paper's figures: (file name, run scenario, run figure file).
FIGURES: tuple[tuple[str, str, str], ...] = (
    ("fig04-S2-trajectories.png", "S2", "trajectories.png"),
    ("fig05-S2-position_errors.png", "S2", "position_errors.png"),
    ("fig06-S2-sigma2.png", "S2", "sigma2.png"),
    ("fig07-S2-sigma3.png", "S2", "sigma3.png"),
    ("fig08-S2-wheels.png", "S2", "wheels.png"),
    ("fig09-E6-trajectories.png", "E6", "trajectories.png"),
    ("fig10-E6-position_errors.png", "E6", "position_errors.png"),
    ("fig11-E6-sigma2.png", "E6", "sigma2.png"),
    ("fig12-E6-sigma3.png", "E6", "sigma3.png"),
    ("fig13-E6-wheels.png", "E6", "wheels.png"),
)


def _run_one(spec: RunSpec, out: Path) -> dict[str, Any]:
    """Run one spec, write its run directory, return its summary with a few extra figures."""
    sc = get_scenario(spec.scenario)
    params = ControllerParams(**dict(spec.params))
    robot = RobotParams()
    dt = 0.05
    n = sc.robots if spec.robots is None else spec.robots
    duration = sc.duration if spec.duration is None else spec.duration
    whole = [sc.backend] if sc.backend else []  # a reading's backend holds for any size
    assignment = parse_backends(default_specs(sc) if n == sc.robots else whole, n)
    team = BackendTeam(assignment, robot=robot, seed=spec.seed)
    rulebase = load_rulebase() if params.gains == "fuzzy" else None
    q0 = initial_poses(sc, n, seed=spec.seed, robot=robot)
    log = simulate(sc, robots=n, duration=duration, dt=dt, seed=spec.seed, params=params,
                   robot=robot, rulebase=rulebase, q0=q0, backends=team)
    end = np.linalg.norm(log.q[-1, :, :2] - log.q_d[-1, :, :2], axis=1)
    paper_extra = {
        "wheel_min_mm_s": float(log.wheels.min() * 1e3),
        "wheel_max_mm_s": float(log.wheels.max() * 1e3),
        "task3_max_contrib_m_s": float(np.abs(log.contrib[..., 2]).max()),
        "robots_off_50mm": int(np.count_nonzero(end > 0.05)),
    }
    summary = summarize(log, scenario=sc, robots=n, duration=duration, dt=dt, seed=spec.seed,
                        params=params, robot=robot, code_version=code_version(),
                        extra={"rulebase": "shipped swarm_agent/core/data" if rulebase else None,
                               "backend_health": team.health(), "team_kernel": "numpy",
                               "paper_extra": paper_extra},
                        backends=assignment)
    run_dir = out / "runs" / spec.key
    run_dir.mkdir(parents=True, exist_ok=True)
    write_run_dir(run_dir, log, summary, figures=spec.figures, gif=False)
    return summary


def _s1_variants(res: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    head = ["S1 variant", "seeds", "abs err mm (mean over seeds)", "worst seed abs err mm",
            "robots not within 50 mm (sum)", "saturation events (sum)",
            "gain-bound events (sum)", "min sep. m (worst)"]
    rows = []
    for label, p in S1_VARIANTS:
        sums = [res[_key("S1", s, p)] for s in S1_SEEDS]
        abs_err = [s["table1"]["abs_error_mm"] for s in sums]
        rows.append([label, ",".join(map(str, S1_SEEDS)), fmt(float(np.mean(abs_err))),
                     fmt(max(abs_err)), str(sum(s["paper_extra"]["robots_off_50mm"] for s in sums)),
                     str(sum(s["saturation_events"] for s in sums)),
                     str(sum(s["gain_bound_events"] for s in sums)),
                     fmt(min(s["min_separation_m"] for s in sums), digits=3)])
    return head, rows


def _gains(res: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    head = ["run", "gains", "travelled mm", "abs err mm", "sat. events", "gain-bound events",
            "collisions", "min sep. m"]
    rows = []
    for name in ("S1", "S2", "S3"):
        for label, p in GAIN_VARIANTS:
            s = res[_key(name, 0, p)]
            rows.append([name, label, fmt(s["table1"]["travelled_mm"]),
                         fmt(s["table1"]["abs_error_mm"]), str(s["saturation_events"]),
                         str(s["gain_bound_events"]), str(s["collisions"]),
                         fmt(s["min_separation_m"], digits=3)])
    return head, rows


def _composition(res: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    head = ["run", "composition", "task 3 active", "travelled mm", "abs err mm",
            "wheel range mm/s"]
    rows = []
    for name in ("S2", "S3"):
        for comp in COMPOSITIONS:
            s = res[_key(name, 0, {} if comp == "paper" else {"composition": comp})]
            x = s["paper_extra"]
            rows.append([name, comp, f"{100 * s['task_activity']['task3']:.0f} %",
                         fmt(s["table1"]["travelled_mm"]), fmt(s["table1"]["abs_error_mm"]),
                         f"{x['wheel_min_mm_s']:.0f} .. {x['wheel_max_mm_s']:.0f}"])
    return head, rows


_REPORT_HEAD = ["run", "row", *(HEADINGS[k] for k in TABLE1_KEYS), *EXTRA_HEADINGS]
#: Quantities of the 25 % comparison of the paper readings.
_READING_KEYS = TABLE1_KEYS[:5]


def _readings(res: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    head = ["run", "reading", *(HEADINGS[k] for k in TABLE1_KEYS[:6]),
            "within 25 % (of 5)", "abs err <= paper"]
    rows = []
    for label, name, p in READING_ROWS:
        s = res[_key(name, 0, p)]
        sc = get_scenario(name)
        paper = dict(zip(TABLE1_KEYS, PAPER_TABLE1[sc.paper_row], strict=True))
        run = s["table1"]
        ratios = [run[k] / paper[k] for k in _READING_KEYS]
        within = sum(abs(r - 1.0) <= 0.25 for r in ratios)
        ok = "yes" if run["abs_error_mm"] <= paper["abs_error_mm"] else "no"
        rows.append([name, label, *(fmt(run[k]) for k in TABLE1_KEYS[:6]), str(within), ok])
        rows.append(["", "run / paper", *(f"{r:.2f}" for r in ratios),
                     f"{run['abs_error_mm'] / paper['abs_error_mm']:.2f}", "", ""])
    return head, rows


def render_tables(res: dict[str, dict[str, Any]]) -> dict[str, tuple[list[str], list[list[str]]]]:
    """The tables of docs/results.md whose runs are all in ``res``, by id (:data:`TABLES`)."""
    def table1(r: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
        return _REPORT_HEAD, [row for name in ("S1", "S2", "S3", "S4")
                              for row in report_rows(r[_key(name, 0, {})], f"{name}-fuzzy-paper")]

    def experiments(r: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
        return _REPORT_HEAD, [row for e in range(1, 9)
                              for row in report_rows(r[_key(f"E{e}", 0, {})], f"E{e}")]

    makers = {"table1": table1, "s1-variants": _s1_variants, "ablation-gains": _gains,
              "ablation-composition": _composition, "experiments": experiments,
              "readings": _readings}
    out = {}
    for tid in TABLES:
        try:
            out[tid] = makers[tid](res)
        except KeyError:  # a partial run (generate(runs=...)) lacks this table's runs
            continue
    return out


def parse_markdown_tables(text: str) -> dict[str, tuple[list[str], list[list[str]]]]:
    """Tables marked ``<!-- paper:ID -->`` in a markdown text: heading and rows, by id.

    The table is the first block of ``|`` lines after the marker; its rule line is skipped.
    """
    out: dict[str, tuple[list[str], list[list[str]]]] = {}
    lines = text.splitlines()
    for i, line in enumerate(lines):
        s = line.strip()
        if not (s.startswith("<!-- paper:") and s.endswith("-->")):
            continue
        tid = s[len("<!-- paper:"):-3].strip()
        j = i + 1
        while j < len(lines) and not lines[j].lstrip().startswith("|"):
            j += 1
        block = []
        while j < len(lines) and lines[j].lstrip().startswith("|"):
            block.append([c.strip() for c in lines[j].strip().strip("|").split("|")])
            j += 1
        if len(block) < 2:
            raise ValueError(f"marker paper:{tid} is not followed by a markdown table")
        out[tid] = (block[0], block[2:])
    return out


def generate(
    out: Path,
    *,
    runs: Sequence[RunSpec] = RUNS,
    jobs: int = 1,
    progress: Callable[[int, int, str, float], None] | None = None,
) -> dict[str, Any]:
    """Run every spec, then write the figures and tables under ``out``.

    Parameters
    ----------
    out : Path
        Output directory (created): ``runs/KEY/`` run directories, ``figures/figNN-*.png``,
        ``tables.md``, ``tables.json``.
    runs : sequence of RunSpec
        What to run (default: everything behind docs/results.md).
    jobs : int
        Worker processes; the results do not depend on it (every run is seeded).
    progress : callable, optional
        Called as ``progress(done, total, key, seconds)`` after each run.

    Returns
    -------
    dict
        ``tables`` (id to heading and rows), ``summaries`` (key to summary), ``figures``
        (paths written).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, dict[str, Any]] = {}
    total = len(runs)
    if jobs <= 1:
        for spec in runs:
            t0 = time.monotonic()
            res[spec.key] = _run_one(spec, out)
            if progress is not None:
                progress(len(res), total, spec.key, time.monotonic() - t0)
    else:
        t0 = time.monotonic()
        # each run in a fresh interpreter: a worker that ran other runs before gave a chaotic
        # row other last bits (S1's paper-controller seeds, S3 soft; 2026-12-25), so a
        # table would depend on which worker took which run
        with ProcessPoolExecutor(max_workers=jobs, max_tasks_per_child=1) as pool:
            futures = {pool.submit(_run_one, spec, out): spec.key for spec in runs}
            for fut in as_completed(futures):
                res[futures[fut]] = fut.result()
                if progress is not None:  # seconds since the start, with parallel workers
                    progress(len(res), total, futures[fut], time.monotonic() - t0)
    figures = []
    (out / "figures").mkdir(exist_ok=True)
    for target, name, source in FIGURES:
        drawn = next((s for s in runs if s.scenario == name and s.figures), None)
        if drawn is None:
            continue
        dst = out / "figures" / target
        shutil.copyfile(out / "runs" / drawn.key / source, dst)
        figures.append(dst)
    tables = render_tables(res)
    parts = ["# Tables of docs/results.md, regenerated by `swarm paper`", ""]
    for tid, (head, rows) in tables.items():
        parts += [f"<!-- paper:{tid} -->", markdown_table(head, rows), ""]
    (out / "tables.md").write_text("\n".join(parts))
    (out / "tables.json").write_text(json.dumps(
        {tid: {"head": h, "rows": r} for tid, (h, r) in tables.items()}, indent=1))
    return {"tables": tables, "summaries": res, "figures": figures}
