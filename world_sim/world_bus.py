"""The world-sim's side of the bus: its subscriptions, publishers and liveliness view.

:class:`WorldBus` (used by :func:`world_sim.process.run_world`) moves the bytes: it hands
the agents' commands, health reports and tokens and the team's stop and shape to the pure
:class:`~world_sim.command_book.CommandBook`, which decides every rule about them (identity,
the wheel limit, lockstep collection, real-time latest and staleness, the live set), and it
publishes the roster, the tick and every robot's state, and holds the clock while the team
is short of agents. The stepping loops, the backends and the log stay in
:mod:`world_sim.process`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import zenoh

from swarm_agent.bus import DropCounter, keys, membership, schema
from swarm_agent.bus.faults import FaultInjector, parse_faults
from swarm_agent.bus.inbound import source_of
from swarm_agent.bus.session import LivelinessWatch, direct_callback
from swarm_agent.core import ShapeSchedule
from swarm_agent.core.roster import Roster

from .command_book import CommandBook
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
    while they touch it or its :class:`~world_sim.command_book.CommandBook` (``book``),
    which holds every rule about the received messages. In real time each robot's command
    key has its own bounded slot (a ring of ``CMD_SLOT``) and the book keeps each robot's
    newest valid command: a robot that floods its key loses its own commands only.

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
        #: Guards the book; notified when a tick's commands are complete, on a liveliness
        #: change and on a failure of the receiving thread.
        self.cond = threading.Condition()
        self.book = CommandBook(c.team, c.robots, mode=c.mode, robot=c.robot,
                                cmd_timeout_s=c.cmd_timeout_s, roster_policy=c.roster_policy,
                                drops=self.drops)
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
        #: Real time: messages lost to a full per-key slot, per source key.
        self.overflow_by_source: dict[str, int] = {}
        self.src = str(session.zid())
        self.state_seq = 0
        self.injector = FaultInjector(parse_faults(c.faults), salt=10**6) if c.faults else None
        on_cmd = self.injector.wrap("cmd", self._cb) if self.injector is not None else self._cb

        direct = direct_callback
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

    @property
    def schedule(self) -> ShapeSchedule | None:
        """The newest valid shape's schedule (None before the first)."""
        return self.book.schedule

    @property
    def estop(self) -> bool:
        """The latched emergency stop."""
        return self.book.estop

    def _alive_changed(self, key: str, up: bool) -> None:
        with self.cond:
            if self.book.alive(key, up):
                self.cond.notify_all()

    def live_agents(self) -> set[int]:
        """The agents whose liveliness token is up."""
        with self.cond:
            return set(self.book.live)

    def receive(self, key: str, payload: bytes, recv: float) -> None:
        """Hand one message to the book (any thread); wake the loop when a tick is complete.

        An unexpected exception is kept in ``failure`` and re-raised by the main thread.
        """
        try:
            with self.cond:
                cmd = self.book.offer(key, payload, recv)
                if (cmd is not None and self.config.mode == "lockstep"
                        and self.book.complete()):
                    self.cond.notify_all()
        except Exception as exc:  # re-raised in the main thread
            _log.exception("world-sim: failure while handling %s", key)
            with self.cond:
                self.failure = self.failure or exc
                self.cond.notify_all()

    def poll(self) -> None:
        """Real time: take the commands (and twice a second the health reports) waiting.

        Each key's ring is read in arrival order, so the book ends with the newest valid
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

    def check(self) -> None:
        """Re-raise a failure of the receiving thread in the caller's thread."""
        if self.failure is not None:
            raise RuntimeError(f"world-sim: message handling failed: {self.failure!r}") \
                from self.failure

    def conflict_report(self) -> dict[str, int]:
        """Conflicting publishers per key (:meth:`CommandBook.conflict_report`), logged."""
        with self.cond:
            out = self.book.conflict_report()
        if out:
            _log.warning("world-sim: conflicting publishers (two live sources on one key): %s",
                         out)
        return out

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
        with self.cond:
            live = self.book.roster_now()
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
                obstacle: np.ndarray, only: Iterable[int] | None = None) -> None:
        """Publish the states of every robot (or of those in ``only``), one put each.

        Each carries its robot's sensed closest robot.
        """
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
            self.book.expect(k)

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
                if not self.book.pending():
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
            got = self.book.take()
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
        """Real time: the commands to apply now, and this step's counts.

        :meth:`CommandBook.latest_commands` for the roster's live robots.
        """
        with self.cond:
            return self.book.latest_commands(now, self.roster.live)

    def statistics(self) -> dict[str, Any]:
        """The bus side's figures for the run summary (JSON-ready)."""
        with self.cond:
            late = self.book.late_commands
            agent_drops = dict(self.book.agent_drops)
            agent_health = dict(self.book.agent_health)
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
            "agent_drops": {str(i): v for i, v in sorted(agent_drops.items())},
            "agent_health": {str(i): v for i, v in sorted(agent_health.items())},
            "roster_events": self.roster_events,
            "router_gaps": gaps,
        }

    def close(self) -> None:
        """Stop watching liveliness and end the fault injector's thread, if any."""
        self.alive.close()
        if self.injector is not None:
            self.injector.close()
