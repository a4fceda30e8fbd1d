"""One in-process run of a preset: checked settings in, a run directory out.

``swarm sim`` parses and checks its flags into a :class:`SimConfig` and calls
:func:`run_in_process`; the run itself (the log sink, :func:`world_sim.engine.simulate`,
the summary, the run directory) lives here, below the CLI. :func:`check_memory` refuses a
run whose log would not fit in the memory available now (:func:`world_sim.engine.memory_estimate`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import ControllerParams, RobotParams, RuleBase, Scenario
from swarm_agent.core.jit import enabled as jit_enabled

from .backends import BackendAssignment, BackendTeam
from .engine import memory_estimate, simulate

if TYPE_CHECKING:
    from .columnar import ChunkedLog
    from .runstats import RunStats
    from .teamlog import TeamLog

__all__ = ["LOG_FORMATS", "SimConfig", "available_bytes", "check_memory", "run_in_process"]

#: Log formats of a run (``SimConfig.log_format``).
LOG_FORMATS = ("auto", "csv", "parquet")


@dataclass(frozen=True)
class SimConfig:
    """Everything an in-process run needs, checked (by ``swarm sim``'s flags, for one).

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
        Backend specs (see :mod:`world_sim.backends.team`); the preset's hardware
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
        from .columnar import CSV_MAX_ROBOTS

        return self.log_format == "parquet" or (self.log_format == "auto"
                                                and self.robots > CSV_MAX_ROBOTS)

    @property
    def samples(self) -> int:
        """Samples of the run's log, the start included."""
        return round(self.duration / self.dt) + 1


def available_bytes() -> int | None:
    """Memory available to a new allocation (Linux ``MemAvailable``), or None if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_memory(config: SimConfig, *, reported: bool) -> None:
    """Refuse a run whose log would not fit in the memory available now.

    An in-memory log holds every sample; a streamed (Parquet) one holds one chunk.
    ``reported``: some robots report poses other than their true ones (a non-ideal backend).

    Raises
    ------
    ValueError
        Naming the memory needed and the memory available.
    """
    from .columnar import CHUNK_ROWS

    n, samples = config.robots, config.samples
    if config.columnar:
        samples = min(samples, max(1, CHUNK_ROWS // n) + 1)
    need = memory_estimate(n, samples, reported=reported)
    have = available_bytes()
    if have is not None and need > have:
        raise ValueError(f"{n} robots over {samples} samples need about {need / 2**30:.1f} GiB, "
                         f"{have / 2**30:.1f} GiB are available")


def run_in_process(config: SimConfig, *, q0: NDArray[np.float64], team: BackendTeam,
                   assignment: BackendAssignment, robot: RobotParams,
                   progress: Callable[[int, int], None] | None = None,
                   writing: Callable[[], None] | None = None) -> dict[str, Any]:
    """Run a preset in process and write its run directory.

    Parameters
    ----------
    config : SimConfig
        Checked settings.
    q0 : ndarray of shape (n, 3)
        Start poses (:func:`world_sim.step.initial_poses`).
    team : BackendTeam
        The robots' backends, built from ``assignment``.
    assignment : BackendAssignment
        Which robot runs on which backend (``parse_backends(config.backends, n)``).
    robot : RobotParams
        The robots' geometry and limits.
    progress : callable, optional
        ``progress(step, total)`` after each step.
    writing : callable, optional
        Called once the run is done, before the run directory is written.

    Returns
    -------
    dict
        The summary written to ``config.out / "summary.json"``.
    """
    from .rundir import SUMMARY_NAME, code_version, write_run_dir
    from .summary import summarize

    c = config
    sink: ChunkedLog | None = None
    if c.columnar:
        from .columnar import LOG_NAME, ChunkedLog

        (c.out / SUMMARY_NAME).unlink(missing_ok=True)  # the directory is changing now
        sink = ChunkedLog(c.out / LOG_NAME, c.robots, dt=c.dt, reported=not team.all_ideal,
                          meta={"scenario": c.scenario.name, "seed": c.seed})
    log: TeamLog | ChunkedLog
    reduced: TeamLog | RunStats
    if sink is None:
        log = reduced = simulate(
            c.scenario, robots=c.robots, duration=c.duration, dt=c.dt, seed=c.seed,
            params=c.params, robot=robot, rulebase=c.rulebase, q0=q0, progress=progress,
            backends=team)
    else:
        log = simulate(c.scenario, robots=c.robots, duration=c.duration, dt=c.dt, seed=c.seed,
                       params=c.params, robot=robot, rulebase=c.rulebase, q0=q0,
                       progress=progress, backends=team, log=sink)
        reduced = sink.close()
    if writing is not None:
        writing()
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
