"""One world step, sense -> record -> apply, shared by both world loops.

The in-process engine (:func:`world_sim.engine.simulate`) and the world-sim process
(:func:`world_sim.process.run_world`) differ only in where the commands come from: the
engine calls the controller on the whole team, the process asks the agents over the bus.
Everything the world does around that is here, once:

1. :meth:`WorldStep.sense` reads the backends' poses and emulates each robot's range
   sensor (:func:`sense`: all ``n^2`` distances up to :data:`DENSE_MAX` robots, one k-d tree
   above), in the robot's believed frame;
2. :meth:`WorldStep.record` stores sample ``k`` in the :class:`~world_sim.teamlog.TeamLog`
   and books the pairs of robots that came into contact at this step (:class:`ContactBook`);
3. :meth:`WorldStep.apply` hands the command to the backends.

Per step the cost is O(n log n) in time and O(n) in memory (plus the pairs in contact).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import (
    Diagnostics,
    RobotParams,
    Scenario,
    closest_robot,
    pairwise_distances,
    shape_state,
    slot_angles,
    slots,
)

from .backends import BackendTeam
from .teamlog import LogSink

__all__ = [
    "DEFAULT_SENSOR_RANGE",
    "DENSE_MAX",
    "START_MARGIN",
    "ContactBook",
    "Observation",
    "Sensed",
    "WorldStep",
    "initial_poses",
    "sense",
    "sensed_in_belief",
]

Array = NDArray[np.float64]
Codes = NDArray[np.int64]

#: Range of the emulated sonar ring, m (Pioneer 3 sonars read up to about 5 m).
DEFAULT_SENSOR_RANGE = 5.0

#: Above this team size sensing uses a k-d tree instead of all n^2 distances.
DENSE_MAX = 256

#: Clearance between random start positions beyond contact (two footprint radii), m.
START_MARGIN = 0.3

_NO_CODES: Codes = np.empty(0, dtype=np.int64)


class Sensed(NamedTuple):
    """What the emulated sensors see at one instant.

    Attributes
    ----------
    obstacle : ndarray of shape (n, 2)
        Each robot's closest robot within range, world frame; NaN where none.
    min_separation : float
        Smallest distance between two robots, m (inf for one robot).
    contacts : ndarray of int64
        Pairs ``i < j`` strictly closer than the contact distance, coded ``i * n + j``,
        sorted ascending.
    """

    obstacle: Array
    min_separation: float
    contacts: Codes


def sense(pos: Array, *, sensor_range: float, contact: float) -> Sensed:
    """Closest robot in range, minimum separation and pairs in contact.

    Parameters
    ----------
    pos : ndarray of shape (n, 2)
        Positions, m (finite).
    sensor_range : float
        Range of the emulated sensor, m.
    contact : float
        Centre distance below which two robots touch, m (two footprint radii).

    Returns
    -------
    Sensed

    Notes
    -----
    Up to :data:`DENSE_MAX` robots all ``n^2`` distances are formed
    (:func:`~swarm_agent.core.pairwise_distances`); above, one k-d tree answers both
    questions in O(n log n) with the same answers: among robots at exactly the same
    distance the lowest index is taken, as ``argmin`` does.
    """
    n = pos.shape[0]
    if n > DENSE_MAX:
        return _sense_tree(pos, sensor_range, contact)
    D = pairwise_distances(pos)
    obstacle, _ = closest_robot(pos, sensor_range=sensor_range, distances=D)
    if n < 2:
        return Sensed(obstacle, math.inf, _NO_CODES)
    sep = float(D.min())
    codes = _NO_CODES
    if sep < contact:
        ii, jj = np.nonzero(np.triu(contact > D, 1))
        codes = ii.astype(np.int64) * n + jj
    return Sensed(obstacle, sep, codes)


def _sense_tree(pos: Array, sensor_range: float, contact: float) -> Sensed:
    """:func:`sense` for a large team: one k-d tree, O(n log n)."""
    from scipy.spatial import cKDTree

    n = pos.shape[0]
    tree = cKDTree(pos)
    k = 3  # itself and two more: a tie for the closest shows as a tie at the last column
    d, idx = tree.query(pos, k=k, workers=-1)  # over every core; same answers
    rows = np.arange(n)
    d = np.where(idx == rows[:, None], np.inf, d)
    dj = d.min(axis=1)
    tied = d == dj[:, None]
    j = np.where(tied, idx, n).min(axis=1)  # the lowest index at the smallest distance
    for r in np.flatnonzero(tied[:, -1]).tolist():  # more robots may tie beyond column k
        j[r], dj[r] = _closest_of(tree, pos, r, k)
    hit = dj <= sensor_range
    obstacle = np.where(hit[:, None], pos[j], np.nan)
    sep = float(dj.min())
    codes = _NO_CODES
    if sep < contact:
        cand = tree.query_pairs(contact, output_type="ndarray")
        diff = pos[cand[:, 0]] - pos[cand[:, 1]]
        cand = np.sort(cand[np.sqrt(np.einsum("ij,ij->i", diff, diff)) < contact], axis=1)
        codes = np.sort(cand[:, 0].astype(np.int64) * n + cand[:, 1])  # strict, as the dense test
    return Sensed(obstacle, sep, codes)


def _closest_of(tree: Any, pos: Array, r: int, k: int) -> tuple[int, float]:
    """Robot ``r``'s closest robot, lowest index among ties, however many tie (rare)."""
    n = pos.shape[0]
    while True:
        k = min(n, 2 * k)
        d, idx = tree.query(pos[r], k=k)
        d = np.where(idx == r, np.inf, d)
        best = d.min()
        tied = d == best
        if not tied[-1] or k == n:
            return int(idx[tied].min()), float(best)


class ContactBook:
    """Pairs of robots that touched during a run, booked as each contact starts.

    A pair in contact over many steps is booked once: each step's pairs are compared with
    the previous step's (a sorted search, O(m log m) for m pairs in contact now), and only
    the new ones reach the log. Nothing is kept of pairs that are no longer in contact.
    """

    def __init__(self, n: int) -> None:
        self.n = n
        self._last: Codes = _NO_CODES

    def new_pairs(self, codes: Codes) -> list[tuple[int, int]]:
        """Pairs ``(i, j)`` of ``codes`` (sorted :attr:`Sensed.contacts`) not in contact before."""
        last, self._last = self._last, codes
        if codes.size == 0:
            return []
        if last.size:
            at = np.minimum(np.searchsorted(last, codes), last.size - 1)
            codes = codes[last[at] != codes]
        i, j = np.divmod(codes, self.n)
        return list(zip(i.tolist(), j.tolist(), strict=True))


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
    if q_true is q_rep:
        return obstacle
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


class Observation(NamedTuple):
    """The world at the start of a step, as the robots are told it.

    Attributes
    ----------
    q, q_rep : ndarray of shape (n, 3)
        True and reported poses.
    wheels : ndarray of shape (n, 2)
        Measured wheel speeds.
    obstacle : ndarray of shape (n, 2)
        Each robot's sensed closest robot in its believed frame (NaN where none).
    min_separation : float
        Smallest true distance between two robots, m.
    contacts : ndarray of int64
        :attr:`Sensed.contacts`.
    """

    q: Array
    q_rep: Array
    wheels: Array
    obstacle: Array
    min_separation: float
    contacts: Codes


class WorldStep:
    """Sense, record and apply for one team: the world side of every step.

    Parameters
    ----------
    team : BackendTeam
        The robots (reset to their start poses).
    log : LogSink
        Where samples go: a :class:`~world_sim.teamlog.TeamLog` in memory
        (:func:`~world_sim.teamlog.empty_log`) or a streaming log.
    steps : int
        ``K``: the command of the last sample ``K`` is recorded, not applied.
    dt : float
        Step, s.
    robot : RobotParams
        Footprint: two radii are the contact distance.
    sensor_range : float
        Range of the emulated sensor, m.
    """

    def __init__(self, team: BackendTeam, log: LogSink, *, steps: int, dt: float,
                 robot: RobotParams, sensor_range: float) -> None:
        self.team, self.log, self.steps, self.dt = team, log, steps, dt
        self.sensor_range = sensor_range
        self.contact = 2.0 * robot.radius
        self.contacts = ContactBook(team.n)

    def sense(self) -> Observation:
        """Read the backends and emulate every robot's range sensor."""
        team = self.team
        q = team.true_pose()
        q_rep = q if team.all_ideal else team.pose()  # an ideal robot knows its pose
        wheels = team.wheels()
        s = sense(q[:, :2], sensor_range=self.sensor_range, contact=self.contact)
        obstacle = team.sensed(sensed_in_belief(s.obstacle, q, q_rep))
        return Observation(q, q_rep, wheels, obstacle, s.min_separation, s.contacts)

    def record(self, k: int, obs: Observation, cmd: Array, diag: Diagnostics) -> None:
        """Store sample ``k``: the true poses, the command and the controller's diagnostics."""
        log = self.log
        log.record(k, q=obs.q, q_d=diag.q_d, wheels=cmd, sigma2_err=diag.sigma2_err,
                   sigma3_err=diag.sigma3_err, lam2=diag.lam2, lam3=diag.lam3,
                   contrib=diag.contrib, task1_active=diag.task1_active,
                   saturated=diag.saturated, min_separation=obs.min_separation,
                   gain_bounded=diag.gain_bounded)
        new = self.contacts.new_pairs(obs.contacts)
        if new:
            log.overlap_pairs.update(new)

    def apply(self, k: int, obs: Observation, cmd: Array) -> None:
        """Move the robots over the step (not after the last sample); log what they reported."""
        if k < self.steps:
            self.team.apply(cmd, dt=self.dt)
        if not self.team.all_ideal:
            self.log.record_applied(k, q_reported=obs.q_rep, wheels_applied=self.team.applied())


def initial_poses(scenario: Scenario, n: int, *, seed: int, robot: RobotParams) -> Array:
    """Start poses: on the slots (heading ``theta_d`` by default), or seeded random.

    Parameters
    ----------
    scenario : Scenario
        The preset; ``start`` selects the rule, ``start_heading`` the headings on the slots
        (``slot``: ``theta_d``; ``aligned``: all ``start_heading_angle``; ``random``: seeded
        uniform in [-pi, pi)). Random starts never overlap.
    n : int
        Team size.
    seed : int
        Seed of ``np.random.default_rng`` for random starts.
    robot : RobotParams
        Footprint radius for the no-overlap rule (centres at least ``2 r +``
        :data:`START_MARGIN` m apart).

    Returns
    -------
    ndarray of shape (n, 3)
        Poses.

    Raises
    ------
    ValueError
        If ``n`` robots do not fit in the square of random starts.

    Notes
    -----
    Random starts are drawn one position at a time, uniform in the square, and kept when
    they are far enough from every position kept before (at most ``max(10^5, 100 n)``
    draws). A grid of cells one gap wide finds the positions kept nearby, so the cost is
    O(n) and not O(n^2); the draws and the positions kept are those of the plain loop.
    """
    if scenario.start == "slots":
        st = slots(shape_state(scenario.schedule, 0.0), slot_angles(n), scale_floor=1e-9)
        theta = st.theta
        if scenario.start_heading == "aligned":
            theta = np.full(n, scenario.start_heading_angle)
        elif scenario.start_heading == "random":
            theta = np.random.default_rng(seed).uniform(-np.pi, np.pi, size=n)
        return np.concatenate([st.pos, theta[:, None]], axis=1)
    rng = np.random.default_rng(seed)
    gap = 2.0 * robot.radius + START_MARGIN
    half = scenario.random_half_width
    pos = _random_starts(rng, n, half, gap, tries=max(100000, 100 * n))
    if len(pos) < n:
        raise ValueError(f"cannot place {n} non-overlapping robots in a {2 * half} m square")
    theta = rng.uniform(-np.pi, np.pi, size=n)
    return np.concatenate([np.array(pos).reshape(n, 2), theta[:, None]], axis=1)


def _random_starts(rng: np.random.Generator, n: int, half: float, gap: float, *,
                   tries: int) -> list[tuple[float, float]]:
    """Sequential rejection sampling of ``n`` positions at least ``gap`` apart."""
    kept: list[tuple[float, float]] = []
    cells: dict[tuple[int, int], list[int]] = {}
    drawn = 0
    while len(kept) < n and drawn < tries:
        # Never more draws than could still be kept: the stream is the plain loop's.
        batch = rng.uniform(-half, half, size=(min(n - len(kept), tries - drawn), 2))
        drawn += len(batch)
        for x, y in batch.tolist():
            cx, cy = math.floor(x / gap), math.floor(y / gap)
            if all(_apart(x, y, kept[m], gap) for a in (cx - 1, cx, cx + 1)
                   for b in (cy - 1, cy, cy + 1) for m in cells.get((a, b), ())):
                cells.setdefault((cx, cy), []).append(len(kept))
                kept.append((x, y))
    return kept


def _apart(x: float, y: float, o: tuple[float, float], gap: float) -> bool:
    """``np.hypot(x - o_x, y - o_y) >= gap``, with ``math.hypot`` where it cannot differ."""
    d = math.hypot(x - o[0], y - o[1])
    if abs(d - gap) > 1e-9 * gap:  # far from the edge: both hypots agree on the side
        return d > gap
    return bool(np.hypot(x - o[0], y - o[1]) >= gap)
