"""In-process team simulator: the whole team in one process, on ideal kinematics.

Pure numpy: it calls the same :func:`swarm_agent.core.control_step` as the agent process,
vectorised over the team, and integrates eq. (1) exactly over each step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    RuleBase,
    Scenario,
    closest_robot,
    control_step,
    integrate_unicycle,
    pairwise_distances,
    shape_state,
    slot_angles,
    slots,
)
from swarm_agent.core.roster import make_roster

__all__ = ["TeamLog", "initial_poses", "ring_neighbours", "simulate"]

Array = NDArray[np.float64]

#: Range of the emulated sonar ring, m (Pioneer 3 sonars read up to about 5 m).
DEFAULT_SENSOR_RANGE = 5.0


@dataclass
class TeamLog:
    """Everything a run records, sample ``k`` at ``t[k]`` (the command applies over the step).

    Shapes are (T,), (T, n, 3), (T, n, 2) and (T, n) as named in the fields.
    """

    t: Array
    q: Array
    q_d: Array
    wheels: Array
    sigma2_err: Array
    sigma3_err: Array
    lam2: Array
    lam3: Array
    contrib: Array
    task1_active: Array
    saturated: Array
    min_separation: Array
    overlap_pairs: set[tuple[int, int]] = field(default_factory=set)


def ring_neighbours(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices of robot ``i``'s ring neighbours ``i-1`` and ``i+1`` (mod n)."""
    idx = np.arange(n)
    return (idx - 1) % n, (idx + 1) % n


def initial_poses(scenario: Scenario, n: int, *, seed: int, robot: RobotParams) -> Array:
    """Start poses: on the slots (heading ``theta_d``), or seeded random, never overlapping.

    Parameters
    ----------
    scenario : Scenario
        The preset; ``start`` selects the rule.
    n : int
        Team size.
    seed : int
        Seed of ``np.random.default_rng`` for random starts.
    robot : RobotParams
        Footprint radius for the no-overlap rule (centres at least ``2 r + 0.3`` m apart).

    Returns
    -------
    ndarray of shape (n, 3)
        Poses.
    """
    phi = slot_angles(n)
    if scenario.start == "slots":
        st = slots(shape_state(scenario.schedule, 0.0), phi, scale_floor=1e-9)
        return np.concatenate([st.pos, st.theta[:, None]], axis=1)
    rng = np.random.default_rng(seed)
    gap = 2.0 * robot.radius + 0.3
    half = scenario.random_half_width
    pos: list[Array] = []
    for _ in range(100000):
        p = rng.uniform(-half, half, size=2)
        if all(np.hypot(*(p - o)) >= gap for o in pos):
            pos.append(p)
            if len(pos) == n:
                break
    if len(pos) < n:
        raise ValueError(f"cannot place {n} non-overlapping robots in a {2 * half} m square")
    theta = rng.uniform(-np.pi, np.pi, size=n)
    return np.concatenate([np.array(pos), theta[:, None]], axis=1)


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
    outages: Sequence[tuple[int, float, float]] = (),
    roster_policy: str = "respace",
) -> TeamLog:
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
    outages : sequence of (robot, t_down, t_up)
        Robot ``robot`` is dead (zero wheels, out of the ring) for ``t_down <= t < t_up``,
        as when its agent process dies; the others re-link and re-space under
        ``roster_policy`` (:mod:`swarm_agent.core.roster`), as the distributed runtime does.
    roster_policy : str
        ``"respace"`` or ``"hold"``.

    Returns
    -------
    TeamLog
        ``K + 1`` samples, ``K = round(duration / dt)``.
    """
    if robots < 1:
        raise ValueError(f"robots must be at least 1, got {robots}")
    if not (dt > 0.0 and duration > 0.0):
        raise ValueError("dt and duration must be positive")
    n, K = robots, round(duration / dt)
    q = initial_poses(scenario, n, seed=seed, robot=robot) if q0 is None else np.array(q0, float)
    phi = slot_angles(n)
    prev, nxt = ring_neighbours(n)
    valid = np.full(n, n > 1)
    wheels = np.zeros((n, 2))
    T = K + 1
    log = TeamLog(
        t=np.arange(T, dtype=float) * dt, q=np.empty((T, n, 3)), q_d=np.empty((T, n, 3)),
        wheels=np.empty((T, n, 2)), sigma2_err=np.empty((T, n, 3)),
        sigma3_err=np.empty((T, n, 3)), lam2=np.empty((T, n, 3)), lam3=np.empty((T, n, 3)),
        contrib=np.empty((T, n, 3)), task1_active=np.empty((T, n), bool),
        saturated=np.empty((T, n), bool), min_separation=np.empty(T),
    )
    contact = 2.0 * robot.radius
    dead: frozenset[int] = frozenset()
    for k in range(T):
        t = k * dt
        if outages:
            now_dead = frozenset(r for r, a, b in outages if a <= t < b)
            if now_dead != dead:
                dead = now_dead
                roster = make_roster(n, set(range(n)) - dead, roster_policy)
                phi, (prev, nxt) = roster.phis(), roster.links()
                valid = np.full(n, len(roster.live) > 1)
        D = pairwise_distances(q[:, :2])
        obstacle, _ = closest_robot(q[:, :2], sensor_range=sensor_range, distances=D)
        inp = ControlInput(q=q, wheels=wheels, phi=phi, q_prev=q[prev], phi_prev=phi[prev],
                           prev_valid=valid, q_next=q[nxt], phi_next=phi[nxt],
                           next_valid=valid, obstacle=obstacle)
        cmd, diag = control_step(inp, shape_state(scenario.schedule, t), params=params,
                                 robot=robot, rulebase=rulebase)
        if dead:
            cmd[sorted(dead)] = 0.0
        log.q[k], log.q_d[k], log.wheels[k] = q, diag.q_d, cmd
        log.sigma2_err[k], log.sigma3_err[k] = diag.sigma2_err, diag.sigma3_err
        log.lam2[k], log.lam3[k], log.contrib[k] = diag.lam2, diag.lam3, diag.contrib
        log.task1_active[k], log.saturated[k] = diag.task1_active, diag.saturated
        log.min_separation[k] = D.min() if n > 1 else np.inf
        if n > 1 and log.min_separation[k] < contact:
            ii, jj = np.nonzero(np.triu(contact > D, 1))
            log.overlap_pairs.update(zip(ii.tolist(), jj.tolist(), strict=True))
        if k < K:
            q = integrate_unicycle(q, cmd, dt=dt, half_axle=robot.half_axle)
            wheels = cmd
        if progress is not None:
            progress(k + 1, T)
    return log
