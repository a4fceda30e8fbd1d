"""One robot's process: the decentralized controller on the Zenoh bus.

The agent subscribes to exactly seven key expressions (its own state, its two ring
neighbours' states, its sensed-closest-robot channel, the shape, the stop and the roster;
the world-sim carries the sensed reading inside the robot's own state), publishes its wheel
command and its health report, and declares a liveliness token once it has the shape. It
calls :func:`swarm_agent.core.control_step_one` (floats in and out), which is
:func:`~swarm_agent.core.control_step` for ``n = 1``: the one controller the in-process
simulator runs for the whole team.

In lockstep mode it answers tick ``k`` as soon as it holds its own state, both neighbours'
states and its sensed message for ``k``. In real-time mode it runs its own loop at
``rate_hz`` on the latest data, and treats data older than ``stale_s`` as lost.

Threads: in lockstep the data messages (states, sensed) are decoded and stored in zenoh's
receiving thread, under the agent's lock (``zenoh.handlers.Callback(..., indirect=False)``:
no Python thread per subscriber, no queue hop), and the message that completes a tick's
inputs also computes and publishes the answer there, so a tick costs the agent no thread
wake-up. In real time the data messages wait in a ring channel per subscriber (zenoh's own
buffer, no Python on arrival) and the loop takes them at each cycle: the world publishes
twice as often as the agent's loop runs, and a message costs Python time once, in a batch.
The rare control messages (shape, stop, roster) go through a queue to the main thread, which
re-links subscribers, publishes the health report and, in real time, runs the loop.
"""

from __future__ import annotations

import logging
import math
import queue
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import zenoh

from .bus import DropCounter, keys, membership, schema
from .bus.faults import FaultInjector, parse_faults
from .bus.session import DEFAULT_LEASE_MS, open_client, validate_endpoint
from .core import ControllerParams, RobotParams, RuleBase, control_step_one, shape_state

__all__ = ["AgentConfig", "control_args", "run_agent"]

_log = logging.getLogger("swarm_agent.agent")

#: Real time: messages a data subscriber's ring channel holds between two loop cycles; the
#: world publishes about two per cycle, so only a flood overflows it (the oldest go first,
#: uncounted: ``counters.ring_full`` counts the cycles that found a ring full).
RING_SIZE = 64


@dataclass(frozen=True)
class AgentConfig:
    """Settings of one agent process.

    Attributes
    ----------
    robot_id : int
        This robot's id (its slot index).
    neighbors : tuple of int
        Ids of the ring neighbours ``(i - 1, i + 1)``.
    team : str
        Key namespace.
    connect : str
        Router endpoint.
    mode : str
        ``"lockstep"`` or ``"realtime"``.
    rate_hz : float
        Control loop rate in real-time mode, Hz.
    stale_s : float
        Age beyond which real-time data is treated as lost, s.
    ready_timeout_s : float
        Bound on the wait for the first shape message, s.
    health_period_s : float
        Period of the health report on ``.../diag``, s.
    params, robot : ControllerParams, RobotParams
        Controller and robot settings.
    rulebase : Path or None
        TS rule base file for ``gains="fuzzy"`` (None: the shipped one).
    lease_ms : int
        Zenoh transport lease, ms.
    shape_stale_s : float
        The shape is reported stale (``counters.shape_stale``) once no shape message has
        arrived for this long, s; the agent keeps using the last one.
    faults : str or None
        Fault injection on received messages (:mod:`swarm_agent.bus.faults` spec), for tests.
    """

    robot_id: int
    neighbors: tuple[int, int]
    team: str = keys.DEFAULT_TEAM
    connect: str = "tcp/127.0.0.1:7447"
    mode: str = "lockstep"
    rate_hz: float = 10.0
    stale_s: float = 0.5
    ready_timeout_s: float = 30.0
    health_period_s: float = 1.0
    params: ControllerParams = field(default_factory=ControllerParams)
    robot: RobotParams = field(default_factory=RobotParams)
    rulebase: Path | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    shape_stale_s: float = 3.0
    faults: str | None = None

    def __post_init__(self) -> None:
        if self.faults is not None:
            parse_faults(self.faults)  # raises ValueError with the reason
        keys.robot_key(self.team, self.robot_id, "state")  # validates team and id
        if len(self.neighbors) != 2:
            raise ValueError(f"AgentConfig.neighbors must hold 2 ids, got {self.neighbors!r}")
        for j in self.neighbors:
            keys.robot_key(self.team, j, "state")
        if self.robot_id in self.neighbors:
            raise ValueError(f"robot {self.robot_id} cannot be its own neighbour; give two other ids "
                             f"(got neighbours {self.neighbors})")
        validate_endpoint(self.connect)
        if self.mode not in schema.MODES:
            raise ValueError(f"AgentConfig.mode must be one of {schema.MODES}, got {self.mode!r}")
        for name, lo, hi in (("rate_hz", 0.1, 1000.0), ("stale_s", 1e-3, 60.0),
                             ("ready_timeout_s", 0.1, 3600.0), ("health_period_s", 0.05, 3600.0),
                             ("shape_stale_s", 0.01, 3600.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"AgentConfig.{name} must be in [{lo}, {hi}], got {v!r}")

    def subscriptions(self) -> list[str]:
        """Return the key expressions this agent subscribes to, without duplicates."""
        own = [keys.robot_key(self.team, self.robot_id, "state")]
        nb = [keys.robot_key(self.team, j, "state") for j in self.neighbors]
        rest = [keys.robot_key(self.team, self.robot_id, "sensed"), keys.shape_key(self.team),
                keys.stop_key(self.team), membership.roster_key(self.team)]
        return list(dict.fromkeys(own + nb + rest))


class _Held(NamedTuple):
    msg: Any
    recv: float


def control_args(own: schema.StateMsg, prev: schema.StateMsg | None, nxt: schema.StateMsg | None,
                 sensed: schema.SensedMsg | None) -> tuple[Any, ...]:
    """The arguments of :func:`control_step_one` from bus messages.

    A missing (None) neighbour is passed as absent; a missing or empty sensed message as no
    obstacle (nothing in range).
    """
    return (own.q, own.wheels, own.phi,
            None if prev is None else (prev.q, prev.phi),
            None if nxt is None else (nxt.q, nxt.phi),
            None if sensed is None else sensed.obstacle)


def _percentile(ordered: list[float], p: float) -> float:
    """``numpy.percentile(x, p)`` (linear interpolation) of the sorted, non-empty ``ordered``.

    Plain Python on purpose: numpy's first ``percentile`` call costs an agent process about
    1.5 MiB of resident memory (docs/benchmarks.md), for 2000 numbers once a second.
    """
    pos = (len(ordered) - 1) * p / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


class _Agent:
    """State of a running agent; whoever touches it holds ``lock``.

    zenoh's receiving thread (data messages) and the main thread (control messages, health,
    the real-time loop) share it. Subscribers are declared and undeclared only by the main
    thread and never under the lock (:meth:`relink`), so that zenoh's thread, which may be
    waiting for the lock, never has to finish first.
    """

    def __init__(self, config: AgentConfig, session: zenoh.Session,
                 rulebase: RuleBase | None) -> None:
        c = self.config = config
        self.session = session
        self.rulebase = rulebase
        self.drops = DropCounter(_log)
        #: Guards everything below: zenoh's receive thread and the main thread share it.
        self.lock = threading.Lock()
        #: Control messages (shape, stop, roster) for the main thread.
        self.inbox: queue.Queue[tuple[str, bytes, float]] = queue.Queue()
        #: An exception raised while handling data in zenoh's thread, re-raised by the main loop.
        self.failure: BaseException | None = None
        self.own: _Held | None = None
        self.prev: _Held | None = None
        self.next: _Held | None = None
        self.sensed: _Held | None = None
        self.shape: schema.ShapeMsg | None = None
        self.answered: tuple[int, bytes] | None = None
        self.estop = False
        self.counters = {"commands": 0, "resent": 0, "stale_own": 0, "stale_prev": 0,
                         "stale_next": 0, "shape_updates": 0, "estop": 0, "estop_commands": 0,
                         "missed_cycles": 0,
                         "lagging_prev": 0, "lagging_next": 0, "shape_stale": 0,
                         "roster_seq": 0, "relinks": 0, "reordered": 0, "ring_full": 0,
                         "prev_id": c.neighbors[0], "next_id": c.neighbors[1]}
        self.neighbors = c.neighbors
        self.shape_recv = -math.inf
        self.roster_seq = -1
        #: Subscriber changes (keys to undeclare, keys to declare) waiting for :meth:`relink`.
        self.pending_relink: list[tuple[set[str], set[str]]] = []
        self.injector = (FaultInjector(parse_faults(c.faults), salt=c.robot_id) if c.faults
                         else None)
        self.step_s: deque[float] = deque(maxlen=2000)
        self.jitter_s: deque[float] = deque(maxlen=2000)
        self.control_keys = {keys.stop_key(c.team): "stop", keys.shape_key(c.team): "shape",
                             membership.roster_key(c.team): "roster"}
        #: Real time without fault injection: data subscribers are ring channels, polled.
        self.polled = c.mode == "realtime" and self.injector is None
        self.cmd_pub = session.declare_publisher(keys.robot_key(c.team, c.robot_id, "cmd"))
        self.diag_pub = session.declare_publisher(keys.robot_key(c.team, c.robot_id, "diag"))
        self.subs: dict[str, Any] = {}
        self.rings: dict[str, tuple[int, str, Any]] = {}  # key -> (id, channel, subscriber)
        for k in c.subscriptions():
            self._subscribe(k)

    def _subscribe(self, key: str) -> None:
        parts = keys.parse_robot_key(key)
        if parts is not None and self.polled:
            sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(RING_SIZE))
            self.rings[key] = (parts[1], parts[2], sub)
        else:
            sub = self.session.declare_subscriber(key, self._callback(key))
        self.subs[key] = sub

    def _unsubscribe(self, key: str) -> None:
        self.rings.pop(key, None)
        self.subs.pop(key).undeclare()

    def _callback(self, key: str) -> Any:
        parts = keys.parse_robot_key(key)

        def queued(payload: bytes) -> None:
            self.inbox.put((key, payload, time.monotonic()))

        def direct(payload: bytes) -> None:
            assert parts is not None
            self.on_data(key, parts[1], parts[2], payload, time.monotonic())

        put: Callable[[bytes], None] = direct if parts is not None else queued
        if self.injector is not None:
            put = self.injector.wrap(parts[2] if parts else key.rsplit("/", 1)[-1], put)

        def cb(sample: zenoh.Sample) -> None:
            put(sample.payload.to_bytes())
        return zenoh.handlers.Callback(cb, indirect=False)

    def on_data(self, key: str, rid: int, channel: str, payload: bytes, recv: float) -> None:
        """Handle a state or sensed message in the receiving thread (lockstep: maybe answer).

        An unexpected exception is kept in ``failure`` for the main loop to raise: the
        receiving thread must not die silently, and the process must not go on half-broken.
        """
        try:
            with self.lock:
                own = self._receive_data(key, rid, channel, payload, recv)
                if self.config.mode == "lockstep":
                    self.lockstep(own)
        except Exception as exc:  # re-raised in the main thread
            _log.exception("agent %d: failure while handling %s", self.config.robot_id, key)
            self.failure = self.failure or exc

    # -------------------------------------------------------------- receipt
    def poll(self, now: float) -> int:
        """Real time: take every message waiting in the ring channels; return how many.

        Their age counts from ``now`` (the cycle that takes them): at most one loop period
        later than their arrival.
        """
        n = 0
        for key, (rid, channel, sub) in self.rings.items():
            taken = 0
            while (sample := sub.try_recv()) is not None:
                self._receive_data(key, rid, channel, sample.payload.to_bytes(), now)
                taken += 1
            if taken >= RING_SIZE:  # full: older messages may have been dropped uncounted
                self.counters["ring_full"] += 1
            n += taken
        return n

    def receive(self, key: str, payload: bytes, recv: float) -> bool:
        """Validate and store one message; True if it was this robot's own state."""
        c = self.config
        control = self.control_keys.get(key)
        if control is None:
            parts = keys.parse_robot_key(key)
            if parts is None:  # cannot happen: we only subscribe to known keys
                raise RuntimeError(f"message on unexpected key {key!r}")
            return self._receive_data(key, parts[1], parts[2], payload, recv)
        if control == "stop":
            try:
                stop = schema.decode_stop(payload)
            except schema.SchemaError as exc:
                self.drops.reject("stop", exc)
                return False
            if stop.engaged != self.estop:
                _log.warning("agent %d: emergency stop %s by %r (%s)", c.robot_id,
                             "ENGAGED" if stop.engaged else "released", stop.source, stop.reason)
            self.estop = stop.engaged
            self.counters["estop"] = int(stop.engaged)
            return False
        if control == "shape":
            try:
                shape = schema.decode_shape(payload)
            except schema.SchemaError as exc:
                self.drops.reject("shape", exc)
                return False
            if self.shape is None or shape.schedule != self.shape.schedule:
                self.counters["shape_updates"] += 1
            self.shape = shape
            self.shape_recv = recv
            return False
        try:
            roster = membership.decode_roster(payload)
        except schema.SchemaError as exc:
            self.drops.reject("roster", exc)
            return False
        self.apply_roster(roster)
        return False

    def _receive_data(self, key: str, rid: int, channel: str, payload: bytes,
                      recv: float) -> bool:
        """A state or sensed message from robot ``rid``; True if it was this robot's state."""
        c = self.config
        try:
            msg: Any = (schema.decode_state(payload) if channel == "state"
                        else schema.decode_sensed(payload))
            if msg.id != rid:
                raise schema.SchemaError(f"id {msg.id} does not match key {key}")
        except schema.SchemaError as exc:
            self.drops.reject(channel, exc)
            return False
        held = _Held(msg, recv)
        if channel == "sensed":
            if not self._older(self.sensed, held):
                self.sensed = held
            return False
        if rid == c.robot_id and self._older(self.own, held):
            return False
        if rid == self.neighbors[0] and not self._older(self.prev, held):
            self.prev = held
        if rid == self.neighbors[1] and not self._older(self.next, held):
            self.next = held
        if rid == c.robot_id:
            self.own = held
            if msg.sensed is not None:  # the reading rides in the state: no sensed message
                self.sensed = _Held(schema.SensedMsg(msg.id, msg.k, msg.t, msg.stamp,
                                                     *msg.sensed), recv)
            return True
        return False

    def _older(self, held: _Held | None, new: _Held) -> bool:
        """True if ``new`` is older than the fresh data already held (a reordered message)."""
        if held is None or new.msg.k >= held.msg.k or new.msg.id != held.msg.id:
            return False
        if new.recv - held.recv > self.config.stale_s:  # the held data is stale: a new run
            return False
        self.counters["reordered"] += 1
        return True

    def apply_roster(self, msg: membership.RosterMsg) -> None:
        """Re-link to the ring neighbours the roster gives (subscribing to their states)."""
        c = self.config
        if msg.seq == self.roster_seq:
            return
        self.roster_seq = msg.seq
        self.counters["roster_seq"] = msg.seq
        if c.robot_id >= msg.roster.n:
            self.drops.reject("roster", f"robot {c.robot_id} is not in a team of {msg.roster.n}")
            return
        new = msg.roster.neighbours(c.robot_id)
        if new == self.neighbors:
            return
        own = keys.robot_key(c.team, c.robot_id, "state")
        old_keys = {keys.robot_key(c.team, j, "state") for j in self.neighbors} - {own}
        new_keys = {keys.robot_key(c.team, j, "state") for j in new} - {own}
        self.pending_relink.append((old_keys - new_keys, new_keys - old_keys))
        _log.warning("agent %d: roster %d, ring neighbours %s -> %s", c.robot_id, msg.seq,
                     self.neighbors, new)
        self.neighbors = new
        self.prev = self.next = None  # never use the old neighbours' data for the new links
        self.counters["relinks"] += 1
        self.counters["prev_id"], self.counters["next_id"] = new

    def relink(self) -> None:
        """Undeclare and declare the state subscribers :meth:`apply_roster` asked for.

        Called by the main thread without the lock. Until it runs, a message from an old
        neighbour is ignored (its id is no longer a neighbour's); the new neighbours' states
        arrive once subscribed.
        """
        while self.pending_relink:
            gone, added = self.pending_relink.pop(0)
            for k in gone:
                if k in self.subs:
                    self._unsubscribe(k)
            for k in sorted(added):
                if k not in self.subs:
                    self._subscribe(k)

    # -------------------------------------------------------------- control
    def _compute(self, args: tuple[Any, ...], t: float, k: int) -> bytes:
        assert self.shape is not None
        t0 = time.perf_counter()
        q, wheels_in, phi, prev, nxt, obstacle = args
        o = control_step_one(q, wheels_in, phi, prev, nxt, obstacle,
                             shape_state(self.shape.schedule, t), params=self.config.params,
                             robot=self.config.robot, rulebase=self.rulebase)
        self.step_s.append(time.perf_counter() - t0)
        wheels = (float(o.wl), float(o.wr))
        if self.estop:  # latched emergency stop: the controller runs, the wheels do not
            wheels = (0.0, 0.0)
            self.counters["estop_commands"] += 1
        diag = schema.CmdDiag(
            q_d=o.qd, sigma2_err=o.e2, sigma3_err=o.e3, lam2=o.lam2, lam3=o.lam3,
            contrib=o.contrib, task1_active=bool(o.task1_active), saturated=bool(o.saturated),
            invalid=bool(o.invalid), raw_peak=float(o.raw_peak),
            gain_bounded=bool(o.gain_bounded))
        self.counters["commands"] += 1
        return schema.encode_cmd(schema.CmdMsg(
            self.config.robot_id, k, t, time.time(), wheels, self.drops.total, diag))

    def lockstep(self, own_arrived: bool) -> None:
        """Answer the current tick if every input for it is here."""
        if self.own is None or self.shape is None:
            return
        k = self.own.msg.k
        if self.answered is not None and self.answered[0] == k:
            if own_arrived:  # the world-sim re-sent the tick: re-send our answer
                self.cmd_pub.put(self.answered[1])
                self.counters["resent"] += 1
            return
        parts = (self.prev, self.next, self.sensed)
        if any(p is None or p.msg.k != k for p in parts):
            return
        assert self.prev is not None
        assert self.next is not None
        assert self.sensed is not None
        args = control_args(self.own.msg, self.prev.msg, self.next.msg, self.sensed.msg)
        payload = self._compute(args, self.own.msg.t, k)
        self.cmd_pub.put(payload)
        self.answered = (k, payload)

    def realtime(self, now: float) -> None:
        """One real-time control cycle on the latest data."""
        if self.own is None or self.shape is None:
            return
        stale = self.config.stale_s
        if now - self.own.recv > stale:
            self.counters["stale_own"] += 1
            self.cmd_pub.put(schema.encode_cmd(schema.CmdMsg(
                self.config.robot_id, self.own.msg.k, self.own.msg.t, time.time(), (0.0, 0.0),
                self.drops.total, None)))
            return

        def fresh(h: _Held | None, name: str) -> Any:
            if h is None or now - h.recv > stale:
                self.counters["stale_" + name] += 1
                return None
            if self.own is not None and self.own.msg.t - h.msg.t > stale:
                # arrived recently but describes the past (a delayed link): still stale
                self.counters["lagging_" + name] += 1
                return None
            return h.msg

        prev, nxt = fresh(self.prev, "prev"), fresh(self.next, "next")
        sensed = self.sensed.msg if self.sensed and now - self.sensed.recv <= stale else None
        if sensed is not None and self.own.msg.t - sensed.t > stale:
            sensed = None
        args = control_args(self.own.msg, prev, nxt, sensed)
        t = self.own.msg.t + (now - self.own.recv)
        self.cmd_pub.put(self._compute(args, t, self.own.msg.k))

    # -------------------------------------------------------------- health
    def health(self) -> None:
        """Publish the health report."""
        def pct(d: deque[float], p: float) -> float:
            return _percentile(sorted(d), p) * 1e3 if d else math.nan

        stale_shape = time.monotonic() - self.shape_recv > self.config.shape_stale_s
        if stale_shape and not self.counters["shape_stale"]:
            _log.warning("agent %d: no shape message for %.1f s; keeping the last one",
                         self.config.robot_id, self.config.shape_stale_s)
        self.counters["shape_stale"] = int(stale_shape)
        if self.injector is not None:
            self.counters["fault_dropped"] = sum(self.injector.dropped.values())
            self.counters["fault_passed"] = sum(self.injector.delivered.values())
        timing = {"step_p50_ms": pct(self.step_s, 50), "step_p99_ms": pct(self.step_s, 99),
                  "jitter_p50_ms": pct(self.jitter_s, 50),
                  "jitter_p99_ms": pct(self.jitter_s, 99)}
        self.diag_pub.put(schema.encode_health(schema.HealthMsg(
            self.config.robot_id, "agent", time.time(), str(self.session.zid()),
            self.config.mode, dict(self.drops.counts), dict(self.counters), timing)))

    def wait_for_shape(self, stop: threading.Event) -> None:
        """Block until a valid shape message arrived (queried, then subscribed)."""
        c = self.config
        deadline = time.monotonic() + c.ready_timeout_s
        while self.shape is None:
            if stop.is_set():
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"no shape on {keys.shape_key(c.team)} after "
                                   f"{c.ready_timeout_s} s: is the shape server running?")
            for reply in self.session.get(keys.shape_key(c.team), timeout=1.0):
                if reply.ok is not None:
                    self.inbox.put((keys.shape_key(c.team), reply.ok.payload.to_bytes(),
                                    time.monotonic()))
            self.drain(timeout=0.1)

    def drain(self, *, timeout: float) -> bool:
        """Handle queued control messages (waiting up to ``timeout`` for the first).

        Returns True if any was handled. Re-raises a failure of the receiving thread.
        """
        if self.failure is not None:
            raise RuntimeError(f"agent {self.config.robot_id}: message handling failed: "
                               f"{self.failure!r}") from self.failure
        try:
            item = self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return False
        while True:
            with self.lock:
                own = self.receive(*item)
                if self.config.mode == "lockstep":  # a shape may complete a tick
                    self.lockstep(own)
            self.relink()
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return True


def _install_signals(stop: threading.Event) -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())


def run_agent(config: AgentConfig, *, stop: threading.Event | None = None,
              rulebase: RuleBase | None = None) -> int:
    """Run one agent until ``stop`` is set (or SIGTERM/SIGINT in the main thread).

    Parameters
    ----------
    config : AgentConfig
        Checked settings.
    stop : threading.Event, optional
        Set to end the run.
    rulebase : RuleBase, optional
        TS rule base; loaded from ``config.rulebase`` when needed and not given.

    Returns
    -------
    int
        Process exit code, 0 on a clean stop.

    Raises
    ------
    TimeoutError
        If no shape arrives within ``config.ready_timeout_s``.
    """
    stop = stop or threading.Event()
    _install_signals(stop)
    c = config
    if c.params.gains == "fuzzy" and rulebase is None:
        from .rulebase_io import load_rulebase

        rulebase = load_rulebase(c.rulebase)
    with open_client(c.connect, lease_ms=c.lease_ms) as session:
        agent = _Agent(c, session, rulebase)
        agent.wait_for_shape(stop)
        token = session.liveliness().declare_token(keys.alive_key(c.team, "agent", c.robot_id))
        _log.info("agent %d ready on %s (team %s, %s)", c.robot_id, c.connect, c.team, c.mode)
        period = 1.0 / c.rate_hz
        next_cycle = time.monotonic()
        next_health = time.monotonic()
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= next_health:
                    with agent.lock:
                        agent.health()
                    next_health = now + c.health_period_s
                if c.mode == "lockstep":
                    agent.drain(timeout=min(0.1, max(0.0, next_health - now)))
                    continue
                agent.drain(timeout=max(0.0, min(next_cycle, next_health) - now))
                now = time.monotonic()
                if now >= next_cycle:
                    with agent.lock:
                        agent.jitter_s.append(now - next_cycle)
                        agent.poll(now)
                        agent.realtime(now)
                    next_cycle += period
                    if next_cycle < now:  # overran: skip missed cycles, keep the phase
                        skipped = math.ceil((now - next_cycle) / period)
                        agent.counters["missed_cycles"] += skipped
                        next_cycle += period * skipped
            with agent.lock:
                agent.health()
        finally:
            token.undeclare()
            if agent.injector is not None:
                agent.injector.close()
    return 0
