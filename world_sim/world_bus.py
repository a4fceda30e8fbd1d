"""The world-sim's side of the bus: its subscriptions, publishers and liveliness view.

:class:`WorldBus` (used by :func:`world_sim.process.run_world`) takes the agents' commands
and health reports, tracks which agents are alive, publishes the roster, the tick and every
robot's state, and holds the clock while the team is short of agents. The stepping loops,
the backends and the log stay in :mod:`world_sim.process`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from swarm_agent.bus import DropCounter, keys, membership, schema
from swarm_agent.bus.faults import FaultInjector, parse_faults
from swarm_agent.bus.session import LivelinessWatch
from swarm_agent.core import ShapeSchedule
from swarm_agent.core.roster import Roster, make_roster

from .config import WorldConfig

__all__ = ["WorldBus"]

_log = logging.getLogger("world_sim.process")


class WorldBus:
    """Bus side of the world-sim: publishers, the received commands, the latest shape.

    Zenoh's receiving thread and the main thread share it; both hold ``cond`` (its lock)
    while they touch it. :func:`~world_sim.process.run_world` never takes the lock: it calls
    :meth:`wait_ready`, :meth:`update_roster`, :meth:`must_hold`, :meth:`hold_clock`,
    :meth:`expect`, :meth:`publish`, :meth:`tick`, :meth:`wait_commands` (lockstep),
    :meth:`sleep_until` and :meth:`latest_commands` (real time), :meth:`statistics` and
    :meth:`close`, and reads ``roster``, ``roster_seq``, ``schedule`` and ``estop``.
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
        """The agents whose liveliness token is up."""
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
        """Publish the tick message of step ``k``."""
        c = self.config
        self.tick_pub.put(schema.encode_tick(schema.TickMsg(
            k, t, time.time(), c.dt, c.robots, c.mode, final)))

    # The face of the stepping loops (run_world): none of them takes ``cond`` itself.

    def must_hold(self) -> bool:
        """Lockstep: nobody can answer (the router is lost, or every agent is gone)."""
        return self.link_down is not None or not self.roster.live

    def expect(self, k: int) -> None:
        """Lockstep: collect the commands for tick ``k`` from now on (before its states go out)."""
        with self.cond:
            self.want_k, self.got = k, {}

    def wait_commands(self, resend: Callable[[], None], stop: threading.Event
                      ) -> tuple[dict[int, schema.CmdMsg], int, bool]:
        """Lockstep: wait until every live agent answered the expected tick (bounded).

        Parameters
        ----------
        resend : callable
            Re-publishes the tick's messages; called every ``resend_s`` without all answers.
        stop : threading.Event
            Ends the wait early.

        Returns
        -------
        got : dict of int to CmdMsg
            The commands received, by robot id.
        resends : int
            How often ``resend`` was called.
        missed : bool
            True if ``deadline_s`` passed first.
        """
        c = self.config
        start = time.monotonic()
        deadline, next_resend = start + c.deadline_s, start + c.resend_s
        resends, missed = 0, False
        with self.cond:
            while not stop.is_set():
                self.check()
                if not self.pending():
                    break
                now = time.monotonic()
                if now >= deadline:
                    missed = True
                    break
                if now >= next_resend:
                    resends += 1
                    resend()
                    next_resend = now + c.resend_s
                self.cond.wait(min(deadline, next_resend, now + 0.5) - now)
            got, self.want_k, self.got = self.got, None, {}
        return got, resends, missed

    def sleep_until(self, until: float, stop: threading.Event) -> None:
        """Real time: wait for the next step, then take the commands that arrived meanwhile."""
        with self.cond:
            while not stop.is_set():
                self.check()
                left = until - time.monotonic()
                if left <= 0.0:
                    break
                self.cond.wait(min(left, 0.1))
        self.poll()

    def latest_commands(self, now: float) -> tuple[dict[int, schema.CmdMsg], dict[str, int]]:
        """Real time: each live robot's latest command, unless older than ``cmd_timeout_s``.

        A robot whose token is gone loses its held command, so that it stops at once.

        Returns
        -------
        got : dict of int to CmdMsg
            The commands to apply, by robot id.
        counts : dict of str to int
            This step's ``dead_robot_ticks``, ``stale_commands`` and ``missing_commands``.
        """
        c = self.config
        live = set(self.roster.live)
        got: dict[int, schema.CmdMsg] = {}
        counts = dict.fromkeys(("dead_robot_ticks", "stale_commands", "missing_commands"), 0)
        with self.cond:
            for i in range(c.robots):
                held = self.latest.get(i)
                if i not in live:
                    self.latest.pop(i, None)
                    counts["dead_robot_ticks"] += 1
                    continue
                if held is None or now - held[1] > c.cmd_timeout_s:
                    counts["stale_commands" if held else "missing_commands"] += 1
                    continue
                got[i] = held[0]
        return got, counts

    def statistics(self) -> dict[str, Any]:
        """The bus side's figures for the run summary (JSON-ready)."""
        with self.cond:
            late = self.late_commands
        gaps: list[dict[str, float | None]] = [dict(g) for g in self.link_gaps]
        if self.link_down:
            gaps.append({"t_s": self.link_down["t_s"], "until_t_s": None, "wall_s": None})
        return {
            "late_commands": late,
            "ring_full": self.ring_full,
            "world_drops": dict(self.drops.counts),
            "world_drops_by_source": dict(sorted(self.drops_by_source.items())),
            "agent_drops": {str(i): v for i, v in sorted(self.agent_drops.items())},
            "agent_health": {str(i): v for i, v in sorted(self.agent_health.items())},
            "roster_events": self.roster_events,
            "router_gaps": gaps,
        }

    def close(self) -> None:
        """Stop watching liveliness and end the fault injector's thread, if any."""
        self.alive.close()
        if self.injector is not None:
            self.injector.close()
