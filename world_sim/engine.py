"""In-process team simulator: the whole team in one process.

Pure numpy: it calls the same :func:`swarm_agent.core.control_step` as the agent process,
vectorised over the team. Each robot moves through its backend (:mod:`world_sim.backends`):
``ideal`` integrates eq. (1) exactly over each step, ``pioneer`` emulates a Pioneer 3-DX.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, TypeVar, overload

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
    pairwise_distances,
    shape_state,
    slot_angles,
    slots,
)
from swarm_agent.core.roster import make_roster

from .backends import BackendTeam, parse_backends

__all__ = ["LogSink", "TeamLog", "initial_poses", "ring_neighbours", "sensed_in_belief", "simulate"]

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
    #: (T, n, 3) poses the robots reported (odometry), where a backend's differ from ``q``.
    q_reported: Array | None = None
    #: (T, n, 2) wheel speeds the actuators ran at, where a backend's differ from ``wheels``.
    wheels_applied: Array | None = None
    #: (T, n) the feasibility bound scaled the adapted gains (``ControllerParams.gain_bound``).
    gain_bounded: Array | None = None
    #: (T, n, 3) gains a teacher controller chose in the same states (``simulate(teacher=)``).
    lam2_teacher: Array | None = None
    lam3_teacher: Array | None = None

    @classmethod
    def allocate(cls, T: int, n: int, *, dt: float, reported: bool = False,
                 teacher: bool = False) -> TeamLog:
        """An empty log of ``T`` samples of ``n`` robots, ``t[k] = k dt``."""
        log = cls(
            t=np.arange(T, dtype=float) * dt, q=np.empty((T, n, 3)), q_d=np.empty((T, n, 3)),
            wheels=np.empty((T, n, 2)), sigma2_err=np.empty((T, n, 3)),
            sigma3_err=np.empty((T, n, 3)), lam2=np.empty((T, n, 3)), lam3=np.empty((T, n, 3)),
            contrib=np.empty((T, n, 3)), task1_active=np.empty((T, n), bool),
            saturated=np.empty((T, n), bool), min_separation=np.empty(T),
            gain_bounded=np.zeros((T, n), bool),
        )
        if reported:
            log.q_reported, log.wheels_applied = np.empty((T, n, 3)), np.empty((T, n, 2))
        if teacher:
            log.lam2_teacher, log.lam3_teacher = np.empty((T, n, 3)), np.empty((T, n, 3))
        return log

    def record(self, k: int, *, q: Array, q_d: Array, wheels: Array, sigma2_err: Array,
               sigma3_err: Array, lam2: Array, lam3: Array, contrib: Array,
               task1_active: NDArray[np.bool_], saturated: NDArray[np.bool_],
               min_separation: float, gain_bounded: NDArray[np.bool_] | None = None) -> None:
        """Store sample ``k`` (the arrays are copied).

        :class:`world_sim.columnar.ChunkedLog` has the same method, so a world step records
        into either.
        """
        self.q[k], self.q_d[k], self.wheels[k] = q, q_d, wheels
        self.sigma2_err[k], self.sigma3_err[k] = sigma2_err, sigma3_err
        self.lam2[k], self.lam3[k], self.contrib[k] = lam2, lam3, contrib
        self.task1_active[k], self.saturated[k] = task1_active, saturated
        if gain_bounded is not None and self.gain_bounded is not None:
            self.gain_bounded[k] = gain_bounded
        self.min_separation[k] = min_separation

    def record_applied(self, k: int, *, q_reported: Array, wheels_applied: Array) -> None:
        """Store sample ``k``'s reported poses and applied wheel speeds (non-ideal backends)."""
        if self.q_reported is None or self.wheels_applied is None:
            raise ValueError("this log was allocated without reported poses")
        self.q_reported[k], self.wheels_applied[k] = q_reported, wheels_applied

    def close(self) -> None:
        """Nothing to flush: the log is in memory (the sinks' common interface)."""



class LogSink(Protocol):
    """What a world step records into (TeamLog, or the streaming ChunkedLog)."""

    overlap_pairs: set[tuple[int, int]]

    def record(self, k: int, *, q: Array, q_d: Array, wheels: Array, sigma2_err: Array,
               sigma3_err: Array, lam2: Array, lam3: Array, contrib: Array,
               task1_active: NDArray[np.bool_], saturated: NDArray[np.bool_],
               min_separation: float, gain_bounded: NDArray[np.bool_] | None = None) -> None:
        """Store sample ``k``."""

    def record_applied(self, k: int, *, q_reported: Array, wheels_applied: Array) -> None:
        """Store sample ``k``'s reported poses and applied wheel speeds."""

    def close(self) -> object:
        """Flush what is buffered (a sink may return its reductions)."""


_Sink = TypeVar("_Sink", bound=LogSink)

#: Above this team size the engine senses with a k-d tree instead of all n^2 distances.
DENSE_MAX = 256


def _sense_large(pos: Array, sensor_range: float, contact: float
                 ) -> tuple[Array, float, NDArray[np.intp] | None]:
    """Closest robot in range, minimum separation and overlapping pairs (coded ``i * n + j``).

    O(n log n) with a k-d tree, for teams above :data:`DENSE_MAX`.

    Same answers as :func:`~swarm_agent.core.closest_robot` on
    :func:`~swarm_agent.core.pairwise_distances` for finite positions; among robots at exactly
    the same distance the lowest index is taken, as ``argmin`` does, when at most four robots
    tie.
    """
    from scipy.spatial import cKDTree

    n = pos.shape[0]
    tree = cKDTree(pos)
    d, idx = tree.query(pos, k=min(n, 5))
    own = idx == np.arange(n)[:, None]
    d = np.where(own, np.inf, d)
    # Smallest distance, ties to the lowest index: sort by (distance, index).
    order = np.lexsort((idx, d), axis=1)[:, 0]
    rows = np.arange(n)
    j, dj = idx[rows, order], d[rows, order]
    hit = dj <= sensor_range
    obstacle = np.where(hit[:, None], pos[j], np.nan)
    sep = float(dj.min())
    pairs = None
    if sep < contact:
        cand = tree.query_pairs(contact, output_type="ndarray")
        diff = pos[cand[:, 0]] - pos[cand[:, 1]]
        cand = np.sort(cand[np.sqrt(np.einsum("ij,ij->i", diff, diff)) < contact], axis=1)
        pairs = cand[:, 0] * n + cand[:, 1]  # strict, as the dense test; coded i * n + j
    return obstacle, sep, pairs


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


def sensed_in_belief(obstacle: Array, q_true: Array, q_rep: Array) -> Array:
    """Carry sensed obstacles from the true frame into each robot's believed frame.

    A range sensor measures the obstacle relative to the robot; the robot places it with its
    own (odometric) pose. Rows where the believed pose equals the true one are unchanged.

    Parameters
    ----------
    obstacle : ndarray of shape (n, 2)
        Closest robots in world coordinates (NaN where none).
    q_true, q_rep : ndarray of shape (n, 3)
        True and reported poses.

    Returns
    -------
    ndarray of shape (n, 2)
    """
    off = np.any(q_true != q_rep, axis=1)
    if not off.any():
        return obstacle
    out = obstacle.copy()
    d = q_rep[off, 2] - q_true[off, 2]
    c, s = np.cos(d), np.sin(d)
    rel = obstacle[off] - q_true[off, :2]
    out[off, 0] = q_rep[off, 0] + c * rel[:, 0] - s * rel[:, 1]
    out[off, 1] = q_rep[off, 1] + s * rel[:, 0] + c * rel[:, 1]
    return out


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
    log : TeamLog or LogSink, optional
        Where the samples go: default a new in-memory :class:`TeamLog`; a
        :class:`world_sim.columnar.ChunkedLog` streams them to a Parquet file instead, so that
        memory does not grow with the run. The caller closes it.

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
    T = K + 1
    taught_log: TeamLog | None = None
    if log is None:
        log = taught_log = TeamLog.allocate(T, n, dt=dt, reported=not team.all_ideal,
                                            teacher=teacher is not None)
    elif teacher is not None:
        raise ValueError("a teacher needs the in-memory TeamLog (log=None)")
    contact = 2.0 * robot.radius
    seen = np.empty(0, dtype=np.intp)  # overlapping pairs of a large team, coded i * n + j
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
        q, q_rep, wheels = team.true_pose(), team.pose(), team.wheels()
        if n > DENSE_MAX:
            obstacle, sep, codes = _sense_large(q[:, :2], sensor_range, contact)
            pairs = None
            if codes is not None:
                seen = np.union1d(seen, codes)
        else:
            D = pairwise_distances(q[:, :2])
            obstacle, _ = closest_robot(q[:, :2], sensor_range=sensor_range, distances=D)
            sep = D.min() if n > 1 else np.inf
            pairs = None
            if n > 1 and sep < contact:
                ii, jj = np.nonzero(np.triu(contact > D, 1))
                pairs = zip(ii.tolist(), jj.tolist(), strict=True)
        obstacle = sensed_in_belief(obstacle, q, q_rep)
        obstacle = team.sensed(obstacle)
        inp = ControlInput(q=q_rep, wheels=wheels, phi=phi, q_prev=q_rep[prev], phi_prev=phi[prev],
                           prev_valid=valid, q_next=q_rep[nxt], phi_next=phi[nxt],
                           next_valid=valid, obstacle=obstacle)
        cmd, diag = control_step(inp, shape_state(scenario.schedule, t), params=params,
                                 robot=robot, rulebase=rulebase)
        if dead:
            cmd[sorted(dead)] = 0.0
        if (teacher is not None and taught_log is not None and taught_log.lam2_teacher is not None
                and taught_log.lam3_teacher is not None):
            _, taught = control_step(inp, shape_state(scenario.schedule, t), params=teacher,
                                     robot=robot, rulebase=rulebase)
            taught_log.lam2_teacher[k], taught_log.lam3_teacher[k] = taught.lam2, taught.lam3
        log.record(k, q=q, q_d=diag.q_d, wheels=cmd, sigma2_err=diag.sigma2_err,
                   sigma3_err=diag.sigma3_err, lam2=diag.lam2, lam3=diag.lam3,
                   contrib=diag.contrib, task1_active=diag.task1_active,
                   saturated=diag.saturated, min_separation=sep, gain_bounded=diag.gain_bounded)
        if pairs is not None:
            log.overlap_pairs.update(pairs)
        if k < K:
            team.apply(cmd, dt=dt)
        if not team.all_ideal:
            log.record_applied(k, q_reported=q_rep, wheels_applied=team.applied())
        if progress is not None:
            progress(k + 1, T)
    log.overlap_pairs.update((int(c) // n, int(c) % n) for c in seen.tolist())
    return log
