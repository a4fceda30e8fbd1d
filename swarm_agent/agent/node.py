"""One robot's process: the node that wires the input latch and the controller to the bus.

The agent subscribes to exactly seven key expressions (its own state, its two ring
neighbours' states, its sensed-closest-robot channel, the shape, the stop and the roster;
the world-sim carries the sensed reading inside the robot's own state), publishes its wheel
command and its health report, and declares a liveliness token once it has the shape. What
the controller may use is decided by the pure :class:`~swarm_agent.agent.latch.InputLatch`
(ordering, freshness, staleness, identity from the key); this node only moves bytes in and
out. It calls :func:`swarm_agent.core.control_step_one` (floats in and out), which is
:func:`~swarm_agent.core.control_step` for ``n = 1``: the one controller the in-process
simulator runs for the whole team.

In lockstep mode it answers tick ``k`` as soon as the latch holds its own state, both
neighbours' states and its sensed message for ``k``. In real-time mode it runs its own loop
at ``rate_hz`` on the latest data, and treats data older than ``stale_s`` as lost.

Threads: in lockstep the data messages (states, sensed) are decoded and latched in zenoh's
receiving thread, under the node's lock (:func:`~swarm_agent.bus.session.direct_callback`:
no Python thread per subscriber, no queue hop, one kept Python thread state), and the message that completes a tick's
inputs also computes and publishes the answer there, so a tick costs the agent no thread
wake-up. In real time the data messages wait in a ring channel per key (zenoh's own bounded
buffer, no Python on arrival: a flood on one key overflows that key's ring only) and the
loop takes them at each cycle. The rare control messages (shape, stop, roster) are decoded
on arrival and the newest valid one of each channel waits in that channel's slot for the
main thread (a flood on one channel can neither grow a queue nor push the stop back); the
main thread applies them, re-links subscribers, publishes the health report and, in real
time, runs the loop.
"""

from __future__ import annotations

import gc
import logging
import math
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from swarm_agent.bus import DropCounter, keys, membership, schema
from swarm_agent.bus.faults import FaultInjector, parse_faults
from swarm_agent.bus.inbound import decode_or_drop, source_of
from swarm_agent.bus.session import direct_callback, open_client
from swarm_agent.core import RuleBase, control_step_one, shape_state
from swarm_agent.rulebase_io import load_rulebase

from .config import AgentConfig
from .latch import Held, InputLatch

__all__ = ["CONTROL_DECODERS", "RING_SIZE", "AgentNode", "run_agent"]

_log = logging.getLogger("swarm_agent.agent")

#: Real time: messages a data subscriber's ring channel holds between two loop cycles; the
#: world publishes about two per cycle, so only a flood overflows it (the oldest go first,
#: uncounted: ``counters.ring_full`` counts the cycles that found a ring full).
RING_SIZE = 64

#: Lockstep: the longest the main thread sleeps when no control message comes, s (it
#: notices a ``stop`` event set by another thread within this time).
_IDLE_S = 0.5

#: Decoders of the control channels, in the order the main thread applies them.
CONTROL_DECODERS: dict[str, Callable[[bytes], Any]] = {
    "stop": schema.decode_stop, "roster": membership.decode_roster,
    "shape": schema.decode_shape,
}


def _percentile(ordered: list[float], p: float) -> float:
    """``numpy.percentile(x, p)`` (linear interpolation) of the sorted, non-empty ``ordered``.

    Plain Python on purpose: numpy's first ``percentile`` call costs an agent process about
    1.5 MiB of resident memory (docs/benchmarks.md), for 2000 numbers once a second.
    """
    pos = (len(ordered) - 1) * p / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


class AgentNode:
    """A running agent: subscribers and publishers around an :class:`InputLatch`.

    zenoh's receiving thread (data and control messages) and the main thread (control,
    health, the real-time loop) share it; whoever touches it holds ``lock``. Subscribers
    are declared and undeclared only by the main thread and never under the lock
    (:meth:`relink`), so that zenoh's thread, which may be waiting for the lock, never has
    to finish first.
    """

    def __init__(self, config: AgentConfig, session: zenoh.Session,
                 rulebase: RuleBase | None) -> None:
        c = self.config = config
        self.session = session
        self.rulebase = rulebase
        self.drops = DropCounter(_log)
        #: Guards everything below: zenoh's receive thread and the main thread share it.
        self.lock = threading.Lock()
        #: Newest valid control message of each channel, for the main thread (under lock).
        self.slots: dict[str, tuple[Any, float]] = {}
        self.wake = threading.Event()
        #: An exception raised while handling data in zenoh's thread, re-raised by the main loop.
        self.failure: BaseException | None = None
        self.shape: schema.ShapeMsg | None = None
        self.answered: tuple[int, bytes] | None = None
        self.estop = False
        #: The stop was engaged or released since the last health report: report it now.
        self.estop_changed = False
        self.counters = {"commands": 0, "resent": 0, "shape_updates": 0, "estop": 0,
                         "estop_commands": 0, "missed_cycles": 0, "shape_stale": 0,
                         "roster_seq": 0, "relinks": 0, "ring_full": 0,
                         "prev_id": c.neighbors[0], "next_id": c.neighbors[1]}
        self.latch = InputLatch(c.robot_id, c.neighbors, stale_s=c.stale_s, drops=self.drops,
                                counters=self.counters)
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
        self.src = str(session.zid())
        self.cmd_seq = 0
        self.cmd_pub = session.declare_publisher(keys.robot_key(c.team, c.robot_id, "cmd"))
        self.diag_pub = session.declare_publisher(keys.robot_key(c.team, c.robot_id, "diag"))
        self.subs: dict[str, Any] = {}
        self.rings: dict[str, Any] = {}  # key -> (robot id, channel, source, ring subscriber)
        for k in c.subscriptions():
            self._subscribe(k)

    # the latch's view, under the names the node always had
    @property
    def neighbors(self) -> tuple[int, int]:
        """Current ring neighbours ``(prev, next)``."""
        return self.latch.neighbours

    @property
    def own(self) -> Held | None:
        """The own robot's latest state."""
        return self.latch.own

    @own.setter
    def own(self, value: Held | None) -> None:
        self.latch.own = value

    @property
    def prev(self) -> Held | None:
        """The previous neighbour's latest state."""
        return self.latch.prev

    @prev.setter
    def prev(self, value: Held | None) -> None:
        self.latch.prev = value

    @property
    def next(self) -> Held | None:
        """The next neighbour's latest state."""
        return self.latch.next

    @next.setter
    def next(self, value: Held | None) -> None:
        self.latch.next = value

    @property
    def sensed(self) -> Held | None:
        """The own robot's latest sensed reading."""
        return self.latch.sensed

    def _subscribe(self, key: str) -> None:
        parts = keys.parse_robot_key(key)
        data = None if parts is None else (parts[1], parts[2], source_of(parts[1], parts[2]))
        if data is not None and self.polled:
            sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(RING_SIZE))
            self.rings[key] = (*data, sub)
        elif data is not None and self.injector is None:
            sub = self.session.declare_subscriber(key, self._data_callback(*data))
        else:
            sub = self.session.declare_subscriber(key, self._callback(key))
        self.subs[key] = sub

    def _data_callback(self, rid: int, channel: str, source: str) -> Any:
        """Lockstep: a data key's callback, its key parsed once (here), not per message."""
        lockstep = self.config.mode == "lockstep"

        def cb(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            try:
                with self.lock:
                    own = self.latch.receive_from(rid, channel, source, payload,
                                                  time.monotonic())
                    if lockstep:
                        self.lockstep(own)
            except Exception as exc:  # re-raised in the main thread
                self._failed(source, exc)
        return direct_callback(cb)

    def _failed(self, what: str, exc: Exception) -> None:
        _log.exception("agent %d: failure while handling %s", self.config.robot_id, what)
        self.failure = self.failure or exc
        self.wake.set()

    def _unsubscribe(self, key: str) -> None:
        self.rings.pop(key, None)
        self.subs.pop(key).undeclare()

    def _callback(self, key: str) -> Any:
        control = self.control_keys.get(key)

        def put(payload: bytes) -> None:
            self.on_message(key, payload, time.monotonic())

        wrapped: Callable[[bytes], None] = put
        if self.injector is not None:
            wrapped = self.injector.wrap(control or key.rsplit("/", 1)[-1], put)

        def cb(sample: zenoh.Sample) -> None:
            wrapped(sample.payload.to_bytes())
        return direct_callback(cb)

    def on_message(self, key: str, payload: bytes, recv: float) -> None:
        """Handle one message in the receiving thread (lockstep data: maybe answer).

        An unexpected exception is kept in ``failure`` for the main loop to raise: the
        receiving thread must not die silently, and the process must not go on half-broken.
        """
        try:
            with self.lock:
                own = self.receive(key, payload, recv)
                if self.config.mode == "lockstep" and key not in self.control_keys:
                    self.lockstep(own)
        except Exception as exc:  # re-raised in the main thread
            self._failed(key, exc)

    # -------------------------------------------------------------- receipt
    def poll(self, now: float) -> int:
        """Real time: take every message waiting in the ring channels; return how many.

        Their age counts from ``now`` (the cycle that takes them): at most one loop period
        later than their arrival. Each key's newest valid message supersedes the older ones
        that waited with it; those are not decoded (:meth:`InputLatch.receive_newest`).
        """
        n = 0
        for rid, channel, source, sub in self.rings.values():
            waiting = []
            while (sample := sub.try_recv()) is not None:
                waiting.append(sample.payload.to_bytes())
            if len(waiting) >= RING_SIZE:  # full: older messages may have been dropped uncounted
                self.counters["ring_full"] += 1
            n += len(waiting)
            if waiting:
                self.latch.receive_newest(rid, channel, source, waiting, now)
        return n

    def receive(self, key: str, payload: bytes, recv: float) -> bool:
        """Validate one message (hold ``lock``); True if it was this robot's own state.

        A data message goes to the latch; a valid control message to its channel's slot
        (the newest one wins), where :meth:`drain` takes it.
        """
        channel = self.control_keys.get(key)
        if channel is None:
            return self.latch.receive(key, payload, recv)
        msg = decode_or_drop(CONTROL_DECODERS[channel], payload, self.drops, channel)
        if msg is not None:
            self.slots[channel] = (msg, recv)
            self.wake.set()
        return False

    def apply(self, channel: str, msg: Any, recv: float) -> None:
        """Apply a decoded control message (hold ``lock``)."""
        c = self.config
        if channel == "stop":
            if msg.engaged != self.estop:
                _log.warning("agent %d: emergency stop %s by %r (%s)", c.robot_id,
                             "ENGAGED" if msg.engaged else "released", msg.source, msg.reason)
            self.estop_changed = self.estop_changed or msg.engaged != self.estop
            self.estop = msg.engaged
            self.counters["estop"] = int(msg.engaged)
        elif channel == "shape":
            if self.shape is None or msg.schedule != self.shape.schedule:
                self.counters["shape_updates"] += 1
            self.shape = msg
            self.shape_recv = recv
        else:
            self.apply_roster(msg)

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
        self.latch.relink(new)  # never use the old neighbours' data for the new links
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
    def _command(self, k: int, t: float, wheels: tuple[float, float],
                 diag: schema.CmdDiag | None) -> bytes:
        self.cmd_seq += 1
        return schema.encode_cmd(schema.CmdMsg(self.config.robot_id, k, t, time.time(), wheels,
                                               self.drops.total, diag, self.src, self.cmd_seq))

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
        return self._command(k, t, wheels, diag)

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
        inputs = self.latch.complete()
        if inputs is None:
            return
        assert inputs.args is not None
        payload = self._compute(inputs.args, inputs.t, inputs.k)
        self.cmd_pub.put(payload)
        self.answered = (k, payload)

    def realtime(self, now: float) -> None:
        """One real-time control cycle on the latest data."""
        if self.shape is None:
            return
        inputs = self.latch.fresh(now)
        if inputs is None:
            return
        if inputs.args is None:  # own state stale: stand still
            self.cmd_pub.put(self._command(inputs.k, inputs.t, (0.0, 0.0), None))
            return
        self.cmd_pub.put(self._compute(inputs.args, inputs.t, inputs.k))

    # -------------------------------------------------------------- health
    def health(self) -> None:
        """Publish the health report (hold ``lock``)."""
        self.estop_changed = False
        def pct(ordered: list[float], p: float) -> float:
            return _percentile(ordered, p) * 1e3 if ordered else math.nan

        stale_shape = time.monotonic() - self.shape_recv > self.config.shape_stale_s
        if stale_shape and not self.counters["shape_stale"]:
            _log.warning("agent %d: no shape message for %.1f s; keeping the last one",
                         self.config.robot_id, self.config.shape_stale_s)
        self.counters["shape_stale"] = int(stale_shape)
        if self.injector is not None:
            self.counters["fault_dropped"] = sum(self.injector.dropped.values())
            self.counters["fault_passed"] = sum(self.injector.delivered.values())
        steps, jitter = sorted(self.step_s), sorted(self.jitter_s)  # each sorted once a report
        timing = {"step_p50_ms": pct(steps, 50), "step_p99_ms": pct(steps, 99),
                  "jitter_p50_ms": pct(jitter, 50), "jitter_p99_ms": pct(jitter, 99)}
        self.diag_pub.put(schema.encode_health(schema.HealthMsg(
            self.config.robot_id, "agent", time.time(), str(self.session.zid()),
            self.config.mode, dict(self.drops.counts), dict(self.counters), timing)))

    def wait_for_shape(self, stop: threading.Event,
                       gone: Callable[[], bool] | None = None) -> None:
        """Block until a valid shape message arrived (queried, then subscribed).

        Returns early once ``stop`` is set or ``gone()`` (the launcher died) is true.
        """
        c = self.config
        deadline = time.monotonic() + c.ready_timeout_s
        while self.shape is None:
            if stop.is_set() or (gone is not None and gone()):
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"no shape on {keys.shape_key(c.team)} after "
                                   f"{c.ready_timeout_s} s: is the shape server running?")
            for reply in self.session.get(keys.shape_key(c.team), timeout=1.0):
                if reply.ok is not None:
                    with self.lock:
                        self.receive(keys.shape_key(c.team), reply.ok.payload.to_bytes(),
                                     time.monotonic())
            self.drain(timeout=0.1)

    def drain(self, *, timeout: float) -> bool:
        """Apply the waiting control messages (waiting up to ``timeout`` for one).

        Returns True if any was applied. Re-raises a failure of the receiving thread.
        """
        if timeout > 0:
            self.wake.wait(timeout)
        if self.failure is not None:
            raise RuntimeError(f"agent {self.config.robot_id}: message handling failed: "
                               f"{self.failure!r}") from self.failure
        with self.lock:
            self.wake.clear()
            slots, self.slots = self.slots, {}
            for channel in CONTROL_DECODERS:  # the stop first
                if channel in slots:
                    self.apply(channel, *slots[channel])
            if slots and self.config.mode == "lockstep":  # a shape may complete a tick
                self.lockstep(False)
        self.relink()
        return bool(slots)


def _install_signals(stop: threading.Event, wake: threading.Event | None = None) -> None:
    """SIGTERM and SIGINT set ``stop`` (and ``wake``, so that a waiting loop ends at once)."""
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(*_: object) -> None:
        stop.set()
        if wake is not None:
            wake.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, handler)


def run_agent(config: AgentConfig, *, stop: threading.Event | None = None,
              rulebase: RuleBase | None = None, parent_pid: int | None = None) -> int:
    """Run one agent until ``stop`` is set (or SIGTERM/SIGINT in the main thread).

    Parameters
    ----------
    config : AgentConfig
        Checked settings.
    stop : threading.Event, optional
        Set to end the run.
    rulebase : RuleBase, optional
        TS rule base; loaded from ``config.rulebase`` when needed and not given.
    parent_pid : int, optional
        The launcher's pid: the agent stops once its parent is another process (the
        launcher died). Checked by the loop at every health report, so no thread wakes
        for it.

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
        rulebase = load_rulebase(c.rulebase)

    def orphaned() -> bool:
        """True (and ``stop`` set) once this process's parent is no longer ``parent_pid``."""
        if parent_pid is None or os.getppid() == parent_pid:
            return False
        _log.warning("parent %d is gone; stopping", parent_pid)
        stop.set()
        return True

    with open_client(c.connect, lease_ms=c.lease_ms) as session:
        agent = AgentNode(c, session, rulebase)
        _install_signals(stop, agent.wake)
        agent.wait_for_shape(stop, orphaned)
        token = session.liveliness().declare_token(keys.alive_key(c.team, "agent", c.robot_id))
        _log.info("agent %d ready on %s (team %s, %s)", c.robot_id, c.connect, c.team, c.mode)
        # what start-up built stays for the process's life: the collector skips it from now on
        gc.freeze()
        period = 1.0 / c.rate_hz
        health_slack = 0.5 * c.health_period_s
        next_cycle = time.monotonic()
        next_health = time.monotonic()
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= next_health or agent.estop_changed:
                    with agent.lock:
                        agent.health()
                    next_health = now + c.health_period_s
                    if orphaned():
                        break
                if c.mode == "lockstep":  # zenoh's thread answers the ticks: wake for
                    # control messages, the health report, and to see a ``stop`` set by
                    # another thread (a signal also sets ``wake``)
                    agent.drain(timeout=min(_IDLE_S, max(0.0, next_health - now)))
                    continue
                # real time: sleep to the next cycle; the control messages wait in their
                # slots until then (a stop acts on the next command either way). A report
                # due before it goes out on that cycle's wake-up (at most half a report
                # period late), so that reports wake no thread of their own; only a loop
                # slower than that wakes for its report.
                wake_at = (next_cycle if next_cycle <= next_health + health_slack
                           else next_health)
                left = wake_at - now
                if left > 0.0:
                    stop.wait(left)
                agent.drain(timeout=0.0)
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
