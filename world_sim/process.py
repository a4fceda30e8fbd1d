"""The world-sim process: true robot states on the Zenoh bus.

It owns the poses: each robot moves through its backend (:mod:`world_sim.backends`:
``ideal`` integrates the wheel command exactly, ``pioneer`` emulates a Pioneer 3-DX,
``ros2`` drives a real ROS 2 robot), publishes every robot's reported state, and
emulates each robot's range sensor by publishing, to that robot only,
the closest robot within range. It records the same :class:`~world_sim.engine.TeamLog` as
the in-process simulator, so that :func:`world_sim.summary.summarize` applies unchanged.

Lockstep reproduces :func:`world_sim.engine.simulate` step for step: tick ``k`` is
published, every live agent answers with its command for ``k`` (re-sent every
``resend_s``), and the world advances; a command missing at the deadline is a stop.
Real time steps at a fixed rate and applies each robot's latest command, a stop once it is
older than ``cmd_timeout_s``.

Threads: in lockstep every received message is validated and stored in zenoh's receiving
thread, under the world's condition variable (``zenoh.handlers.Callback(...,
indirect=False)``), and the main thread sleeps until the last live agent's command for the
tick arrives (one wake-up per tick, not one per command). In real time the commands and
health reports wait in zenoh ring channels and each step takes them in one batch. The live
agents are tracked from liveliness changes, not re-parsed per message.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from swarm_agent.bus import DropCounter, keys, membership, schema
from swarm_agent.bus.faults import FaultInjector, parse_faults
from swarm_agent.bus.session import DEFAULT_LEASE_MS, LivelinessWatch, open_client
from swarm_agent.core import (
    ControllerParams,
    RobotParams,
    Scenario,
    ShapeSchedule,
    closest_robot,
    pairwise_distances,
    shape_state,
    slot_angles,
    slots,
)
from swarm_agent.core.roster import ROSTER_POLICIES, Roster, make_roster

from .backends import BackendTeam, parse_backends
from .engine import DEFAULT_SENSOR_RANGE, TeamLog, initial_poses, sensed_in_belief

__all__ = ["WorldConfig", "WorldResult", "run_world"]

_log = logging.getLogger("world_sim.process")


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the world-sim process.

    Attributes
    ----------
    scenario : Scenario
        Start rule and default schedule (until the shape server's arrives).
    robots : int
        Team size; agents ``0 .. robots - 1`` are expected.
    mode : str
        ``"lockstep"`` or ``"realtime"``.
    duration, dt : float
        Length of the run and the step, s (real time: ``dt = 1 / rate``).
    seed : int
        Seed of random starts.
    team, connect : str
        Key namespace and router endpoint.
    params, robot : ControllerParams, RobotParams
        Recorded in the summary; ``robot`` also gives the geometry.
    sensor_range : float
        Range of the emulated closest-robot sensor, m.
    deadline_s : float
        Lockstep: longest wait for a tick's commands, s.
    resend_s : float
        Lockstep: re-publish a tick's messages after this long without all answers, s.
    wait_agents_s : float
        Bound on the wait for every agent's liveliness token before tick 0, s.
    cmd_timeout_s : float
        Real time: a command older than this is replaced by a stop, s.
    lease_ms : int
        Zenoh transport lease, ms.
    backends : tuple of str
        ``--backend`` specs (:func:`world_sim.backends.parse_backends`); default all ideal.
    roster_policy : str
        Slots once agents are missing: ``"respace"`` or ``"hold"``
        (:mod:`swarm_agent.core.roster`).
    roster_period_s : float
        The roster is re-published at least this often, s (and at once on a change).
    faults : str or None
        Fault injection on received commands (:mod:`swarm_agent.bus.faults`; channel ``cmd``).
    """

    scenario: Scenario
    robots: int
    mode: str = "lockstep"
    duration: float = 300.0
    dt: float = 0.05
    seed: int = 0
    team: str = "default"
    connect: str = "tcp/127.0.0.1:7447"
    params: ControllerParams = field(default_factory=ControllerParams)
    robot: RobotParams = field(default_factory=RobotParams)
    sensor_range: float = DEFAULT_SENSOR_RANGE
    deadline_s: float = 5.0
    resend_s: float = 0.5
    wait_agents_s: float = 60.0
    cmd_timeout_s: float = 0.5
    lease_ms: int = DEFAULT_LEASE_MS
    backends: tuple[str, ...] = ()
    roster_policy: str = "respace"
    roster_period_s: float = 1.0
    faults: str | None = None

    def __post_init__(self) -> None:
        keys.validate_team(self.team)
        if self.faults is not None:
            parse_faults(self.faults)  # raises ValueError with the reason
        if self.roster_policy not in ROSTER_POLICIES:
            raise ValueError(f"WorldConfig.roster_policy must be one of {ROSTER_POLICIES}, "
                             f"got {self.roster_policy!r}")
        if not 2 <= self.robots <= keys.MAX_ROBOT_ID + 1:
            raise ValueError(f"WorldConfig.robots must be in [2, {keys.MAX_ROBOT_ID + 1}], "
                             f"got {self.robots!r}")
        if self.mode not in schema.MODES:
            raise ValueError(f"WorldConfig.mode must be one of {schema.MODES}, got {self.mode!r}")
        for name, lo, hi in (("duration", 1e-6, 1e7), ("dt", 1e-4, 10.0),
                             ("sensor_range", 0.0, 1e4), ("deadline_s", 1e-3, 3600.0),
                             ("resend_s", 1e-3, 3600.0), ("wait_agents_s", 0.0, 3600.0),
                             ("cmd_timeout_s", 1e-3, 3600.0), ("roster_period_s", 0.01, 3600.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"WorldConfig.{name} must be in [{lo}, {hi}], got {v!r}")
        team = parse_backends(self.backends, self.robots)
        if self.mode == "lockstep" and "ros2" in team.kinds:
            raise ValueError("WorldConfig.mode: a ros2 robot moves in wall-clock time; "
                             "use mode 'realtime'")


@dataclass
class WorldResult:
    """A finished run: the log and the runtime statistics (JSON-ready)."""

    log: TeamLog
    stats: dict[str, Any]


def _empty_log(T: int, n: int, dt: float) -> TeamLog:
    return TeamLog(
        t=(np.arange(T) * dt).astype(np.float64), q=np.empty((T, n, 3)), q_d=np.empty((T, n, 3)),
        wheels=np.empty((T, n, 2)), sigma2_err=np.empty((T, n, 3)),
        sigma3_err=np.empty((T, n, 3)), lam2=np.empty((T, n, 3)), lam3=np.empty((T, n, 3)),
        contrib=np.empty((T, n, 3)), task1_active=np.empty((T, n), bool),
        saturated=np.empty((T, n), bool), min_separation=np.empty(T),
        gain_bounded=np.zeros((T, n), bool),
    )


def _ms_stats(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}


class _World:
    """Bus side of the world-sim: publishers, the received commands, the latest shape.

    Zenoh's receiving thread and the main thread share it; both hold ``cond`` (its lock)
    while they touch it.
    """

    def __init__(self, config: WorldConfig, session: zenoh.Session) -> None:
        c = self.config = config
        self.session = session
        self.drops = DropCounter(_log)
        #: Guards the state below; notified when a tick's commands are complete, on a
        #: liveliness change and on a failure of the receiving thread.
        self.cond = threading.Condition()
        self.live: set[int] = set()  # ids of the live agents' tokens
        self.want_k: int | None = None  # lockstep: the tick whose commands are collected
        self.got: dict[int, schema.CmdMsg] = {}  # lockstep: commands for ``want_k``
        self.late_commands = 0  # lockstep: commands for another tick (ignored)
        self.latest: dict[int, tuple[schema.CmdMsg, float]] = {}  # real time: latest, arrival
        self.failure: BaseException | None = None
        n = c.robots
        self.state_pub = [session.declare_publisher(keys.robot_key(c.team, i, "state"))
                          for i in range(n)]
        self.tick_pub = session.declare_publisher(keys.tick_key(c.team))
        self.roster_pub = session.declare_publisher(membership.roster_key(c.team))
        self.roster = Roster(n, tuple(range(n)), c.roster_policy)
        self.roster_seq = 0
        self.roster_sent = -math.inf
        self.roster_events: list[dict[str, Any]] = []
        self.link_checked = -math.inf
        self.link_down: dict[str, float] | None = None
        self.link_gaps: list[dict[str, float]] = []
        self.schedule: ShapeSchedule | None = None
        self.agent_drops: dict[int, int] = {}
        self.agent_health: dict[int, dict[str, Any]] = {}
        self.estop = False
        self.drops_by_source: dict[str, int] = {}
        self.injector = FaultInjector(parse_faults(c.faults), salt=10**6) if c.faults else None
        on_cmd = self.injector.wrap("cmd", self._cb) if self.injector is not None else self._cb

        def direct(cb: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback[zenoh.Sample]:
            return zenoh.handlers.Callback(cb, indirect=False)

        # Real time without fault injection: commands and health reports wait in ring
        # channels (no Python per arrival) and each step takes them in one batch.
        self.rings: list[Any] = []
        self.ring_size = 8 * n + 64  # a step normally brings n / 2 commands, n / 20 reports
        self.ring_full = 0  # steps that found a ring full (older messages lost uncounted)
        if c.mode == "realtime" and self.injector is None:
            self.rings = [session.declare_subscriber(keys.robot_wildcard(c.team, ch),
                                                     zenoh.handlers.RingChannel(self.ring_size))
                          for ch in ("cmd", "diag")]
            self.subs = list(self.rings)
        else:
            self.subs = [
                session.declare_subscriber(keys.robot_wildcard(c.team, "cmd"), direct(on_cmd)),
                session.declare_subscriber(keys.robot_wildcard(c.team, "diag"), direct(self._cb)),
            ]
        self.subs += [session.declare_subscriber(keys.stop_key(c.team), direct(self._cb)),
                      session.declare_subscriber(keys.shape_key(c.team), direct(self._cb))]
        self.alive = LivelinessWatch(session, keys.alive_wildcard(c.team, "agent"),
                                     on_change=self._alive_changed)

    def _cb(self, sample: zenoh.Sample) -> None:
        self.receive(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())

    def _alive_changed(self, key: str, up: bool) -> None:
        parts = keys.parse_alive_key(key)
        if parts is None or parts[1] != "agent" or not parts[2].isdigit():
            return
        with self.cond:
            (self.live.add if up else self.live.discard)(int(parts[2]))
            self.cond.notify_all()

    def live_agents(self) -> set[int]:
        with self.cond:
            return set(self.live)

    def receive(self, key: str, payload: bytes, recv: float) -> None:
        """Handle one message (any thread): store a command where the main loop looks.

        An unexpected exception is kept in ``failure`` and re-raised by the main thread.
        """
        try:
            with self.cond:
                cmd = self.handle(key, payload)
                if cmd is None:
                    return
                if self.config.mode == "realtime":
                    self.latest[cmd.id] = (cmd, recv)
                elif cmd.k != self.want_k:
                    self.late_commands += 1
                elif cmd.id not in self.got:
                    self.got[cmd.id] = cmd
                    if not self.pending():
                        self.cond.notify_all()
        except Exception as exc:  # re-raised in the main thread
            _log.exception("world-sim: failure while handling %s", key)
            with self.cond:
                self.failure = self.failure or exc
                self.cond.notify_all()

    def poll(self) -> None:
        """Real time: take the commands and health reports waiting in the ring channels.

        A command's age counts from now: at most one step later than its arrival.
        """
        now = time.monotonic()
        for ring in self.rings:
            taken = 0
            while (sample := ring.try_recv()) is not None:
                self.receive(str(sample.key_expr), sample.payload.to_bytes(), now)
                taken += 1
            if taken >= self.ring_size:
                self.ring_full += 1

    def pending(self) -> set[int]:
        """Lockstep: live robots whose command for ``want_k`` is missing (hold ``cond``)."""
        return {i for i in self.live if i < self.config.robots and i not in self.got}

    def check(self) -> None:
        """Re-raise a failure of the receiving thread in the caller's thread."""
        if self.failure is not None:
            raise RuntimeError(f"world-sim: message handling failed: {self.failure!r}") \
                from self.failure

    def handle(self, key: str, payload: bytes) -> schema.CmdMsg | None:
        """Validate one message; return it if it is a command of a robot of this team."""
        c = self.config
        if key == keys.stop_key(c.team):
            try:
                stop = schema.decode_stop(payload)
            except schema.SchemaError as exc:
                self.drops.reject("stop", exc)
                return None
            if stop.engaged != self.estop:
                _log.warning("world-sim: emergency stop %s by %r (%s)",
                             "ENGAGED" if stop.engaged else "released", stop.source, stop.reason)
            self.estop = stop.engaged
            return None
        if key == keys.shape_key(c.team):
            try:
                self.schedule = schema.decode_shape(payload).schedule
            except schema.SchemaError as exc:
                self.drops.reject("shape", exc)
            return None
        parts = keys.parse_robot_key(key)
        if parts is None:
            raise RuntimeError(f"message on unexpected key {key!r}")
        _, rid, channel = parts
        try:
            if rid >= c.robots:
                raise schema.SchemaError(f"robot id {rid} is not in a team of {c.robots}")
            if channel == "diag":
                h = schema.decode_health(payload)
                timing = {k: v if math.isfinite(v) else None for k, v in h.timing.items()}
                self.agent_health[rid] = {"drops": h.drops, "counters": h.counters,
                                          "timing": timing}
                return None
            cmd = schema.decode_cmd(payload)
            if cmd.id != rid:
                raise schema.SchemaError(f"id {cmd.id} does not match key {key}")
            limit = c.robot.wheel_max_speed * (1.0 + 1e-12)
            if max(abs(cmd.wheels[0]), abs(cmd.wheels[1])) > limit:
                raise schema.SchemaError(f"wheel speed beyond {c.robot.wheel_max_speed} m/s")
        except schema.SchemaError as exc:
            self.drops.reject(channel, exc)
            src = f"robot/{rid}/{channel}"  # the key names its sender's robot: per-source count
            self.drops_by_source[src] = self.drops_by_source.get(src, 0) + 1
            return None
        self.agent_drops[rid] = cmd.drops
        return cmd

    def wait_ready(self, stop: threading.Event) -> None:
        """Wait for the shape and every agent's liveliness token (bounded)."""
        c = self.config
        deadline = time.monotonic() + c.wait_agents_s
        want = set(range(c.robots))
        while self.schedule is None or not want <= self.live_agents():
            if stop.is_set():
                return
            if time.monotonic() > deadline:
                missing = sorted(want - self.live_agents())
                what = "no shape message" if self.schedule is None else f"agents {missing}"
                raise TimeoutError(f"world-sim: {what} after {c.wait_agents_s} s")
            if self.schedule is None:
                for reply in self.session.get(keys.shape_key(c.team), timeout=0.5):
                    if reply.ok is not None:
                        self.receive(keys.shape_key(c.team), reply.ok.payload.to_bytes(), 0.0)
            with self.cond:
                self.check()
                self.cond.wait(0.1)

    def update_roster(self, k: int, t: float, wall0: float) -> bool:
        """Re-derive the roster from the live tokens; publish it on a change or when due.

        Returns True if the live set changed (the slot angles may have moved).
        """
        c = self.config
        now = time.monotonic()
        if now - self.link_checked >= 0.25:  # is the router there? (gaps go to the summary)
            self.link_checked = now
            up = bool(list(self.session.info.routers_zid()))
            if not up and self.link_down is None:
                self.link_down = {"t_s": t, "wall": now}
                _log.warning("world-sim: lost the router at t=%.2f s", t)
            elif up and self.link_down is not None:
                gap = {"t_s": self.link_down["t_s"], "until_t_s": t,
                       "wall_s": now - self.link_down["wall"]}
                self.link_gaps.append(gap)
                self.link_down = None
                _log.warning("world-sim: router back after %.2f s", gap["wall_s"])
        live = make_roster(c.robots, self.live_agents(), c.roster_policy)
        changed = live.live != self.roster.live
        if changed:
            self.roster, self.roster_seq = live, self.roster_seq + 1
            self.roster_events.append({"seq": self.roster_seq, "k": k, "t_s": t,
                                       "wall_s": now - wall0, "live": list(live.live)})
            gone = sorted(set(range(c.robots)) - set(live.live))
            _log.warning("world-sim: roster %d at t=%.2f s: %d live, missing %s",
                         self.roster_seq, t, len(live.live), gone)
        if changed or now - self.roster_sent >= c.roster_period_s:
            self.roster_pub.put(membership.encode_roster(membership.RosterMsg(
                self.roster_seq, k, t, time.time(), self.roster)))
            self.roster_sent = now
        return changed

    def hold_clock(self, k: int, t: float, wall0: float, stop: threading.Event) -> None:
        """Lockstep: wait (bounded by ``wait_agents_s``) until the router and an agent are back.

        Raises
        ------
        TimeoutError
            If neither comes back in time.
        """
        c = self.config
        deadline = time.monotonic() + c.wait_agents_s
        while (self.link_down or not self.roster.live) and not stop.is_set():
            if time.monotonic() > deadline:
                raise TimeoutError(f"world-sim: no router or no live agent for {c.wait_agents_s} s")
            with self.cond:
                self.check()
                self.cond.wait(0.1)
            self.update_roster(k, t, wall0)

    def publish(self, k: int, t: float, q: np.ndarray, wheels: np.ndarray, phi: np.ndarray,
                obstacle: np.ndarray, only: set[int] | None = None) -> None:
        """Publish every robot's state, each carrying its sensed closest robot (one put each)."""
        c = self.config
        stamp = time.time()
        ids = range(c.robots) if only is None else sorted(only)
        qs, ws, obs, ph = q.tolist(), wheels.tolist(), obstacle.tolist(), phi.tolist()
        for i in ids:
            ob = obs[i]
            reading = schema.Reading(None if not math.isfinite(ob[0]) else (ob[0], ob[1]),
                                     c.sensor_range)
            qi, wi = qs[i], ws[i]
            self.state_pub[i].put(schema.encode_state(schema.StateMsg(
                i, k, t, stamp, (qi[0], qi[1], qi[2]), (wi[0], wi[1]), ph[i], reading)))

    def tick(self, k: int, t: float, *, final: bool = False) -> None:
        c = self.config
        self.tick_pub.put(schema.encode_tick(schema.TickMsg(
            k, t, time.time(), c.dt, c.robots, c.mode, final)))


def _record(log: TeamLog, k: int, q: np.ndarray, cmd: np.ndarray,
            diags: list[schema.CmdDiag | None], q_d_world: np.ndarray | None, contact: float,
            D: np.ndarray) -> None:
    """Store sample ``k`` as the in-process simulator does (NaN where no diagnostics).

    ``q_d_world`` (the slots) is needed, and given, only where a robot sent no diagnostics.
    """
    log.q[k], log.wheels[k] = q, cmd
    for i, g in enumerate(diags):
        if g is None:
            assert q_d_world is not None
            log.q_d[k, i] = q_d_world[i]
            for arr in (log.sigma2_err, log.sigma3_err, log.lam2, log.lam3, log.contrib):
                arr[k, i] = np.nan
            log.task1_active[k, i] = log.saturated[k, i] = False
            if log.gain_bounded is not None:
                log.gain_bounded[k, i] = False
            continue
        log.q_d[k, i], log.sigma2_err[k, i] = g.q_d, g.sigma2_err
        log.sigma3_err[k, i] = g.sigma3_err
        log.lam2[k, i], log.lam3[k, i], log.contrib[k, i] = g.lam2, g.lam3, g.contrib
        log.task1_active[k, i], log.saturated[k, i] = g.task1_active, g.saturated
        if log.gain_bounded is not None:
            log.gain_bounded[k, i] = g.gain_bounded
    log.min_separation[k] = D.min()
    if log.min_separation[k] < contact:
        ii, jj = np.nonzero(np.triu(contact > D, 1))
        log.overlap_pairs.update(zip(ii.tolist(), jj.tolist(), strict=True))


def _sleep_until(world: _World, until: float, stop: threading.Event) -> None:
    """Real time: wait for the next step, then take the commands that arrived meanwhile."""
    with world.cond:
        while not stop.is_set():
            world.check()
            left = until - time.monotonic()
            if left <= 0.0:
                break
            world.cond.wait(min(left, 0.1))
    world.poll()


def _lockstep_wait(world: _World, resend: Callable[[], None],
                   stats: dict[str, int], stop: threading.Event) -> dict[int, schema.CmdMsg]:
    """Wait until every live agent answered ``world.want_k`` (bounded; re-sends on the way)."""
    c = world.config
    start = time.monotonic()
    deadline, next_resend = start + c.deadline_s, start + c.resend_s
    with world.cond:
        while not stop.is_set():
            world.check()
            if not world.pending():
                break
            now = time.monotonic()
            if now >= deadline:
                stats["deadline_misses"] += 1
                break
            if now >= next_resend:
                stats["resends"] += 1
                resend()
                next_resend = now + c.resend_s
            world.cond.wait(min(deadline, next_resend, now + 0.5) - now)
        got, world.want_k, world.got = world.got, None, {}
    return got


def _make_team(c: WorldConfig, session: zenoh.Session) -> BackendTeam:
    """Build the robots' backends; ``ros2`` groups share the world's Zenoh session."""
    assignment = parse_backends(c.backends, c.robots)
    factory = None
    if "ros2" in assignment.kinds:
        from .ros2 import ros2_factory  # zenoh-dependent, imported only when used

        factory = ros2_factory(session, cmd_timeout_s=c.cmd_timeout_s)
    return BackendTeam(assignment, robot=c.robot, seed=c.seed, ros2_factory=factory)


def run_world(config: WorldConfig, *, stop: threading.Event | None = None,
              progress: Callable[[int, int], None] | None = None,
              on_sample: Callable[[TeamLog, int], None] | None = None) -> WorldResult | None:
    """Run the world until the end of the scenario (or until ``stop`` is set).

    Parameters
    ----------
    config : WorldConfig
        Checked settings.
    stop : threading.Event, optional
        Set to abort; the run then returns None and nothing is recorded.
    progress : callable, optional
        Called as ``progress(step, total)``.
    on_sample : callable, optional
        Called as ``on_sample(log, k)`` once sample ``k`` is recorded (streaming logs).

    Returns
    -------
    WorldResult or None
        The log and runtime statistics; None if stopped early.

    Raises
    ------
    TimeoutError
        If the shape or some agent is not there within ``config.wait_agents_s``.
    """
    stop = stop or threading.Event()
    c = config
    n, K = c.robots, round(c.duration / c.dt)
    T = K + 1
    q0 = initial_poses(c.scenario, n, seed=c.seed, robot=c.robot)
    phi = slot_angles(n)
    log = _empty_log(T, n, c.dt)
    stats = {"deadline_misses": 0, "missing_commands": 0, "resends": 0, "late_commands": 0,
             "ring_full": 0,
             "stale_commands": 0, "estop_ticks": 0, "dead_robot_ticks": 0}
    paused_s = 0.0
    phi_seq = 0  # roster seq that ``phi`` was derived from
    tick_s: list[float] = []
    jitter_s: list[float] = []
    with open_client(c.connect, lease_ms=c.lease_ms) as session:
        world = _World(c, session)
        team = _make_team(c, session)
        team.reset(q0)
        if not team.all_ideal:
            log.q_reported, log.wheels_applied = np.empty((T, n, 3)), np.empty((T, n, 2))
        token = session.liveliness().declare_token(keys.alive_key(c.team, "world", 0))
        try:
            world.wait_ready(stop)
            team.wait_ready(c.wait_agents_s, stop)
            team.reset(q0)
            latest = world.latest
            wall0 = time.monotonic()
            next_step = wall0
            for k in range(T):
                if stop.is_set():
                    team.stop()
                    return None
                t = k * c.dt
                if c.mode == "lockstep" and (world.link_down or not world.roster.live):
                    # nobody can answer (router lost, or every agent gone): hold the clock
                    paused = time.monotonic()
                    world.hold_clock(k, t, wall0, stop)
                    paused_s += time.monotonic() - paused
                world.update_roster(k, t, wall0)
                if world.roster_seq != phi_seq:  # the live set changed: the slots may move
                    phi, phi_seq = world.roster.phis(), world.roster_seq
                if c.mode == "realtime":
                    _sleep_until(world, next_step, stop)
                    jitter_s.append(time.monotonic() - next_step)
                    next_step += c.dt
                q, q_rep, wheels = team.true_pose(), team.pose(), team.wheels()
                t0 = time.monotonic()
                D = pairwise_distances(q[:, :2])
                obstacle, _ = closest_robot(q[:, :2], sensor_range=c.sensor_range, distances=D)
                obstacle = sensed_in_belief(obstacle, q, q_rep)
                obstacle = team.sensed(obstacle)
                if c.mode == "lockstep":
                    with world.cond:  # before the states go out: answers may come at once
                        world.want_k, world.got = k, {}
                world.publish(k, t, q_rep, wheels, phi, obstacle)
                world.tick(k, t)
                assert world.schedule is not None
                cmd_arr = np.zeros((n, 2))
                diags: list[schema.CmdDiag | None] = [None] * n
                if c.mode == "lockstep":
                    got = _lockstep_wait(
                        world, functools.partial(world.publish, k, t, q_rep, wheels, phi,
                                                 obstacle),
                        stats, stop)
                    stats["missing_commands"] += n - len(got)
                    for i, cmd in got.items():
                        cmd_arr[i], diags[i] = cmd.wheels, cmd.diag
                else:
                    now = time.monotonic()
                    live = set(world.roster.live)
                    with world.cond:
                        for i in range(n):
                            held = latest.get(i)
                            if i not in live:  # its token is gone: stop it at once
                                latest.pop(i, None)
                                stats["dead_robot_ticks"] += 1
                                continue
                            if held is None or now - held[1] > c.cmd_timeout_s:
                                stats["stale_commands" if held else "missing_commands"] += 1
                                continue
                            cmd_arr[i], diags[i] = held[0].wheels, held[0].diag
                q_d_world = None
                if any(g is None for g in diags):  # the slots stand in for missing diagnostics
                    st = slots(shape_state(world.schedule, t), phi,
                               scale_floor=c.params.scale_floor)
                    q_d_world = np.concatenate([st.pos, st.theta[:, None]], axis=1)
                if world.estop:  # second line of defence: zero every wheel here too
                    cmd_arr[:] = 0.0
                    stats["estop_ticks"] += 1
                tick_s.append(time.monotonic() - t0)
                _record(log, k, q, cmd_arr, diags, q_d_world, 2.0 * c.robot.radius, D)
                if on_sample is not None:
                    on_sample(log, k)
                if k < K:
                    team.apply(cmd_arr, dt=c.dt)
                if log.q_reported is not None and log.wheels_applied is not None:
                    log.q_reported[k], log.wheels_applied[k] = q_rep, team.applied()
                if progress is not None:
                    progress(k + 1, T)
            wall = time.monotonic() - wall0
            world.tick(K, K * c.dt, final=True)
            with world.cond:
                stats["late_commands"] = world.late_commands
            stats["ring_full"] = world.ring_full
        finally:
            team.stop()
            team.close()
            token.undeclare()
            world.alive.close()
            if world.injector is not None:
                world.injector.close()
    out: dict[str, Any] = {
        "transport": "zenoh", "mode": c.mode, "team": c.team, "steps": T,
        "wall_time_s": wall, "real_time_factor": (K * c.dt) / wall if wall > 0 else None,
        **stats,
        "tick_ms": _ms_stats(tick_s),
        "world_drops": dict(world.drops.counts),
        "world_drops_by_source": dict(sorted(world.drops_by_source.items())),
        "agent_drops": {str(i): v for i, v in sorted(world.agent_drops.items())},
        "agent_health": {str(i): v for i, v in sorted(world.agent_health.items())},
        "backend_health": team.health(),
        "paused_s": paused_s,
        "roster_policy": c.roster_policy,
        "roster_events": world.roster_events,
        "router_gaps": world.link_gaps + ([{"t_s": world.link_down["t_s"], "until_t_s": None,
                                            "wall_s": None}] if world.link_down else []),
    }
    if jitter_s:
        out["jitter_ms"] = _ms_stats(jitter_s)
    return WorldResult(log, out)
