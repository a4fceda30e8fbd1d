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
from typing import Any, cast

import numpy as np
import zenoh

from swarm_agent.bus import DropCounter, keys, membership, schema
from swarm_agent.bus.faults import FaultInjector, parse_faults
from swarm_agent.bus.inbound import SourceWatch, decode_or_drop, decode_robot, source_of
from swarm_agent.bus.session import LivelinessWatch
from swarm_agent.core import ShapeSchedule
from swarm_agent.core.roster import Roster, make_roster

from .config import WorldConfig

__all__ = ["CMD_SLOT", "DIAG_SLOT", "WorldBus"]

_log = logging.getLogger("world_sim.process")

#: Real time: messages each robot's command key may hold between two steps (a step
#: normally brings at most one). A flood on one key overflows that key's slot only.
CMD_SLOT = 8
#: Real time: health reports each robot's diag key may hold (one a second, polled twice).
DIAG_SLOT = 4


class WorldBus:
    """Bus side of the world-sim: publishers, the received commands, the latest shape.

    Zenoh's receiving thread and the main thread share it; both hold ``cond`` (its lock)
    while they touch it.

    Identity comes from the key: a command or a health report counts for the robot its key
    names (canonically), and one whose body names another id is dropped and counted under
    its key (``drops_by_source``). In real time each robot's command key has its own
    bounded slot (a ring of ``CMD_SLOT``) and ``latest`` keeps each robot's newest valid
    command: a robot that floods its key loses its own commands only. Commands carry their
    publisher's ``src`` and ``seq``; two live publishers on one key are counted in
    ``conflicts`` (:class:`~swarm_agent.bus.inbound.SourceWatch`).

    :func:`~world_sim.process.run_world` never takes the lock: it calls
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
        self.conflicts = SourceWatch(_log)
        #: Real time: messages lost to a full per-key slot, per source key.
        self.overflow_by_source: dict[str, int] = {}
        self.src = str(session.zid())
        self.state_seq = 0
        self.injector = FaultInjector(parse_faults(c.faults), salt=10**6) if c.faults else None
        on_cmd = self.injector.wrap("cmd", self._cb) if self.injector is not None else self._cb

        def direct(cb: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback[zenoh.Sample]:
            return zenoh.handlers.Callback(cb, indirect=False)

        # Real time without fault injection: commands and health reports wait in one ring
        # channel per robot and channel (no Python per arrival; bounded per key) and each
        # step takes them in one batch.
        self.rings: list[tuple[int, str, Any]] = []  # (robot id, channel, ring subscriber)
        self.ring_size = CMD_SLOT
        self.ring_full = 0  # rings found full (older messages of that key lost)
        self.diag_polled = -math.inf
        if c.mode == "realtime" and self.injector is None:
            for ch, size in (("cmd", CMD_SLOT), ("diag", DIAG_SLOT)):
                self.rings += [(i, ch, session.declare_subscriber(
                    keys.robot_key(c.team, i, ch), zenoh.handlers.RingChannel(size)))
                    for i in range(n)]
            self.subs = [ring for _, _, ring in self.rings]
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

    @property
    def drops_by_source(self) -> dict[str, int]:
        """Dropped messages per source key (``robot/3/cmd``)."""
        return self.drops.by_source

    def _alive_changed(self, key: str, up: bool) -> None:
        parts = keys.parse_alive_key(key)  # canonical ids only: ``alive/agent/01`` is none
        with self.cond:
            if parts is None or parts[1] != "agent":
                self.drops.reject("alive", f"not a canonical agent token: {key[:120]!r}",
                                  source="non-canonical")
                return
            rid = int(parts[2])
            if rid >= self.config.robots:
                self.drops.reject("alive", f"robot id {rid} is not in a team of "
                                  f"{self.config.robots}", source=f"alive/agent/{rid}")
                return
            (self.live.add if up else self.live.discard)(rid)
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
        """Real time: take the commands (and twice a second the health reports) waiting.

        Each key's ring is read in arrival order, so ``latest`` ends with the newest valid
        command of each robot. A command's age counts from now: at most one step later
        than its arrival. A full ring (its older messages lost) is counted per source.
        """
        now = time.monotonic()
        diag = now - self.diag_polled >= 0.5
        if diag:
            self.diag_polled = now
        for rid, channel, ring in self.rings:
            if channel == "diag" and not diag:
                continue
            taken = 0
            while (sample := ring.try_recv()) is not None:
                self.receive(str(sample.key_expr), sample.payload.to_bytes(), now)
                taken += 1
            if taken >= (CMD_SLOT if channel == "cmd" else DIAG_SLOT):
                src = source_of(rid, channel)
                with self.cond:
                    self.ring_full += 1
                    self.overflow_by_source[src] = self.overflow_by_source.get(src, 0) + 1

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
            stop = decode_or_drop(schema.decode_stop, payload, self.drops, "stop")
            if stop is None:
                return None
            if stop.engaged != self.estop:
                _log.warning("world-sim: emergency stop %s by %r (%s)",
                             "ENGAGED" if stop.engaged else "released", stop.source, stop.reason)
            self.estop = stop.engaged
            return None
        if key == keys.shape_key(c.team):
            shape = decode_or_drop(schema.decode_shape, payload, self.drops, "shape")
            if shape is not None:
                self.schedule = shape.schedule
            return None
        got = decode_robot(key, payload, self.drops, robots=c.robots)  # identity: the key
        if got is None:
            return None
        rid, channel, msg = got
        if channel == "diag":
            if msg.role != "agent":
                self.drops.reject(channel, f"role {msg.role!r} on an agent's diag key",
                                  source=source_of(rid, channel))
                return None
            timing = {k: v if math.isfinite(v) else None for k, v in msg.timing.items()}
            self.agent_health[rid] = {"drops": msg.drops, "counters": msg.counters,
                                      "timing": timing}
            return None
        if channel != "cmd":
            raise RuntimeError(f"message on unexpected key {key!r}")
        limit = c.robot.wheel_max_speed * (1.0 + 1e-12)
        if max(abs(msg.wheels[0]), abs(msg.wheels[1])) > limit:
            self.drops.reject(channel, f"wheel speed beyond {c.robot.wheel_max_speed} m/s",
                              source=source_of(rid, channel))
            return None
        self.conflicts.observe(source_of(rid, channel), msg.src, msg.seq, time.monotonic(),
                               msg.k)
        self.agent_drops[rid] = msg.drops
        return cast(schema.CmdMsg, msg)

    def conflict_report(self) -> dict[str, int]:
        """Conflicting publishers per key: the commands seen here, the states the agents saw.

        An agent reports its own counts in its health counters as ``conflict/robot/{j}/...``;
        where several agents saw one key (neighbours share a state key) the largest count
        stands.
        """
        with self.cond:
            out = dict(self.conflicts.conflicts)
            for health in self.agent_health.values():
                for name, count in health["counters"].items():
                    if name.startswith("conflict/") and count > 0:
                        key = name.removeprefix("conflict/")
                        out[key] = max(out.get(key, 0), count)
        if out:
            _log.warning("world-sim: conflicting publishers (two live sources on one key): %s",
                         out)
        return dict(sorted(out.items()))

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
        self.state_seq += 1  # one count for every state key: it grows by one per put
        seq = self.state_seq
        ids = range(c.robots) if only is None else sorted(only)
        qs, ws, obs, ph = q.tolist(), wheels.tolist(), obstacle.tolist(), phi.tolist()
        for i in ids:
            ob = obs[i]
            reading = schema.Reading(None if not math.isfinite(ob[0]) else (ob[0], ob[1]),
                                     c.sensor_range)
            qi, wi = qs[i], ws[i]
            self.state_pub[i].put(schema.encode_state(schema.StateMsg(
                i, k, t, stamp, (qi[0], qi[1], qi[2]), (wi[0], wi[1]), ph[i], reading,
                self.src, seq)))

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
            "world_overflow_by_source": dict(sorted(self.overflow_by_source.items())),
            "conflicting_publishers": self.conflict_report(),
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
