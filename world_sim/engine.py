"""In-process team simulator: the whole team in one process.

Pure numpy: it calls the same :func:`swarm_agent.core.control_step` as the agent process,
vectorised over the team. Each robot moves through its backend (:mod:`world_sim.backends`):
``ideal`` integrates eq. (1) exactly over each step, ``pioneer`` emulates a Pioneer 3-DX.
With the compiled back-end on (``SWARM_JIT=1``) and every robot ``ideal``, the same world
step runs as one compiled call a step (:mod:`world_sim.step_compiled`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeVar, overload

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    RuleBase,
    Scenario,
    control_step,
    shape_state,
    slot_angles,
)
from swarm_agent.core.roster import make_roster

from .backends import BackendTeam, parse_backends
from .impair import ImpairedLink, Impairments
from .step import DEFAULT_SENSOR_RANGE, WorldStep, initial_poses, sensed_in_belief
from .step_compiled import CompiledWorldStep
from .teamlog import LogSink, TeamLog, empty_log, log_bytes

__all__ = ["LogSink", "TeamLog", "initial_poses", "memory_estimate", "ring_neighbours",
           "sensed_in_belief", "simulate"]

Array = NDArray[np.float64]
_Sink = TypeVar("_Sink", bound=LogSink)

#: Working memory of one team step per robot, bytes (measured: 3.4 kB at 10,000 robots).
STEP_BYTES_PER_ROBOT = 4096
#: The interpreter with numpy and scipy loaded, bytes.
BASE_BYTES = 300 * 2**20


def memory_estimate(robots: int, samples: int, *, reported: bool = False,
                    teacher: bool = False) -> int:
    """Bytes a run of ``robots`` robots over ``samples`` samples needs at its peak, roughly.

    The log holds every sample (:func:`~world_sim.teamlog.log_bytes`); the summary's
    passes over it need about half as much again; one step needs O(n).
    """
    log = log_bytes(samples, robots, reported=reported, teacher=teacher)
    return int(1.5 * log) + STEP_BYTES_PER_ROBOT * robots + BASE_BYTES


def ring_neighbours(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices of robot ``i``'s ring neighbours ``i-1`` and ``i+1`` (mod n)."""
    idx = np.arange(n)
    return (idx - 1) % n, (idx + 1) % n


@overload
def simulate(
    scenario: Scenario,
    *,
    robots: int,
    duration: float,
    dt: float,
    seed: int,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None,
    sensor_range: float = DEFAULT_SENSOR_RANGE,
    q0: Array | None = None,
    progress: Callable[[int, int], None] | None = None,
    backends: BackendTeam | None = None,
    teacher: ControllerParams | None = None,
    outages: Sequence[tuple[int, float, float]] = (),
    roster_policy: str = "respace",
    impairments: Impairments | None = None,
    log: None = None,
) -> TeamLog: ...


@overload
def simulate(
    scenario: Scenario,
    *,
    robots: int,
    duration: float,
    dt: float,
    seed: int,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None,
    sensor_range: float = DEFAULT_SENSOR_RANGE,
    q0: Array | None = None,
    progress: Callable[[int, int], None] | None = None,
    backends: BackendTeam | None = None,
    teacher: ControllerParams | None = None,
    outages: Sequence[tuple[int, float, float]] = (),
    roster_policy: str = "respace",
    impairments: Impairments | None = None,
    log: _Sink,
) -> _Sink: ...


def simulate(
    scenario: Scenario,
    *,
    robots: int,
    duration: float,
    dt: float,
    seed: int,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None,
    sensor_range: float = DEFAULT_SENSOR_RANGE,
    q0: Array | None = None,
    progress: Callable[[int, int], None] | None = None,
    backends: BackendTeam | None = None,
    teacher: ControllerParams | None = None,
    outages: Sequence[tuple[int, float, float]] = (),
    roster_policy: str = "respace",
    impairments: Impairments | None = None,
    log: LogSink | None = None,
) -> LogSink:
    """Run a whole team in process.

    Parameters
    ----------
    scenario : Scenario
        Shape schedule and start rule.
    robots : int
        Team size.
    duration, dt : float
        Length of the run and the control period, s.
    seed : int
        Seed of the random start.
    params, robot : ControllerParams, RobotParams
        Controller and robot settings.
    rulebase : RuleBase or None
        TS rule base for ``gains="fuzzy"``.
    sensor_range : float
        Range of the emulated closest-robot sensor, m.
    q0 : ndarray of shape (n, 3), optional
        Start poses; default :func:`initial_poses`.
    progress : callable, optional
        Called as ``progress(step, total)``.
    backends : BackendTeam, optional
        The robots' backends; default every robot ``ideal``. Agents see the reported poses
        and measured wheels; the log's ``q`` is the ground truth.
    teacher : ControllerParams, optional
        A second controller (e.g. ``gains="oracle"``) evaluated in every visited state
        without acting; its gains go to ``lam2_teacher`` and ``lam3_teacher`` (dataset
        aggregation for the fuzzy identification, world_sim/identify.py).
    outages : sequence of (robot, t_down, t_up)
        Robot ``robot`` is dead (zero wheels, out of the ring) for ``t_down <= t < t_up``,
        as when its agent process dies; the others re-link and re-space under
        ``roster_policy`` (:mod:`swarm_agent.core.roster`), as the distributed runtime does.
    roster_policy : str
        ``"respace"`` or ``"hold"``.
    impairments : Impairments, optional
        Sensing noise, state and command delay, packet loss between the world and the
        controllers (:mod:`world_sim.impair`); default none, the exact link.
    log : LogSink, optional
        Where the samples go: default a new in-memory :class:`TeamLog`; a streaming log
        (:mod:`world_sim.columnar`) writes them to a file as the run goes, so that memory
        does not grow with the run. The caller closes it.

    Returns
    -------
    TeamLog or LogSink
        ``log`` (or the new TeamLog), ``K + 1`` samples, ``K = round(duration / dt)``.
    """
    if robots < 1:
        raise ValueError(f"robots must be at least 1, got {robots}")
    if not (dt > 0.0 and duration > 0.0):
        raise ValueError("dt and duration must be positive")
    n, K = robots, round(duration / dt)
    q = initial_poses(scenario, n, seed=seed, robot=robot) if q0 is None else np.array(q0, float)
    team = backends or BackendTeam(parse_backends([], n), robot=robot, seed=seed)
    if team.n != n:
        raise ValueError(f"backends drive {team.n} robots, the team has {n}")
    team.reset(q)
    phi = slot_angles(n)
    prev, nxt = ring_neighbours(n)
    valid = np.full(n, n > 1)
    phi_prev, phi_next = phi[prev], phi[nxt]  # change only with the roster
    taught: TeamLog | None = None
    if log is None:
        log = taught = empty_log(K + 1, n, dt, reported=not team.all_ideal,
                                 teacher=teacher is not None)
    elif teacher is not None:
        raise ValueError("a teacher needs the in-memory TeamLog (log=None)")
    world = WorldStep(team, log, steps=K, dt=dt, robot=robot, sensor_range=sensor_range)
    link = (ImpairedLink(impairments, n, dt=dt, seed=seed)
            if impairments is not None and impairments.active else None)
    fused = None if outages or teacher is not None or link is not None else CompiledWorldStep.maybe(
        world, phi=phi, prev=prev, nxt=nxt, valid=valid, params=params, robot=robot,
        rulebase=rulebase)
    if fused is not None:  # numba on, every robot ideal: one compiled call a step
        for k in range(K + 1):
            obs, cmd, diag = fused.step(k, shape_state(scenario.schedule, k * dt))
            world.record(k, obs, cmd, diag)
            if progress is not None:
                progress(k + 1, K + 1)
        return log
    dead: frozenset[int] = frozenset()
    for k in range(K + 1):
        t = k * dt
        if outages:
            now_dead = frozenset(r for r, a, b in outages if a <= t < b)
            if now_dead != dead:
                dead = now_dead
                roster = make_roster(n, set(range(n)) - dead, roster_policy)
                phi, (prev, nxt) = roster.phis(), roster.links()
                valid = np.full(n, len(roster.live) > 1)
                phi_prev, phi_next = phi[prev], phi[nxt]
        obs = world.sense()
        q_rep = obs.q_rep
        if link is None:
            # take: a quarter of the cost of fancy indexing at this size, the same rows
            inp = ControlInput(q=q_rep, wheels=obs.wheels, phi=phi,
                               q_prev=q_rep.take(prev, axis=0), phi_prev=phi_prev,
                               prev_valid=valid, q_next=q_rep.take(nxt, axis=0),
                               phi_next=phi_next, next_valid=valid, obstacle=obs.obstacle)
        else:
            seen = link.inputs(q_rep, obs.wheels, obs.obstacle, prev, nxt)
            inp = ControlInput(q=seen.q, wheels=seen.wheels, phi=phi, q_prev=seen.q_prev,
                               phi_prev=phi_prev, prev_valid=valid, q_next=seen.q_next,
                               phi_next=phi_next, next_valid=valid, obstacle=seen.obstacle)
        shape = shape_state(scenario.schedule, t)
        cmd, diag = control_step(inp, shape, params=params, robot=robot, rulebase=rulebase)
        if dead:
            cmd[sorted(dead)] = 0.0
        if (teacher is not None and taught is not None and taught.lam2_teacher is not None
                and taught.lam3_teacher is not None):
            _, tdiag = control_step(inp, shape, params=teacher, robot=robot, rulebase=rulebase)
            taught.lam2_teacher[k], taught.lam3_teacher[k] = tdiag.lam2, tdiag.lam3
        world.record(k, obs, cmd, diag)
        world.apply(k, obs, cmd if link is None else link.command(cmd))
        if progress is not None:
            progress(k + 1, K + 1)
    return log
