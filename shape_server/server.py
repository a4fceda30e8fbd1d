"""The shape server: publishes the formation's schedule and retargets it live.

It publishes the :class:`~swarm_agent.core.ShapeSchedule` on ``swarm/{team}/shape``
periodically and at once on every change, answers queries on the same key with the
current schedule, and serves ``swarm/{team}/shape/set``: a request with target values
makes a new schedule that starts from the current values at the team's time (the latest
tick of the world-sim) and ramps linearly to the targets.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from dataclasses import dataclass

import zenoh

from swarm_agent.bus import DropCounter, keys, schema
from swarm_agent.bus.inbound import decode_or_drop
from swarm_agent.bus.session import DEFAULT_LEASE_MS, open_client, validate_endpoint
from swarm_agent.core import RobotParams, ShapeSchedule, shape_state
from swarm_agent.core.feasibility import spacing_report

__all__ = ["ShapeServerConfig", "retarget", "run_shape_server"]

_log = logging.getLogger("shape_server")


def retarget(
    schedule: ShapeSchedule, t: float, *, a: float | None = None, b: float | None = None,
    m: float | None = None, star_offset: float | None = None, ramp_s: float = 30.0,
    center_x: float | None = None, center_y: float | None = None, rotation: float | None = None,
    star_lobes: int | None = None,
) -> ShapeSchedule:
    """Build a schedule that starts from ``schedule``'s values at ``t`` and ramps to targets.

    Parameters
    ----------
    schedule : ShapeSchedule
        The current schedule.
    t : float
        Team time of the change, s; the new schedule's ``t0``.
    a, b, m, star_offset : float, optional
        Targets; None keeps the current value.
    center_x, center_y, rotation : float, optional
        New centre (m) and rotation (rad) at ``t``; None keeps the current value. They
        change at once: a schedule ramps only a, b, m and the star offset. The centre's
        velocity and the rotation rate are kept.
    star_lobes : int, optional
        New number of lobes of the star term (0-64), at once; None keeps it. With a star
        offset other than 0 the slots jump; ramp the offset to 0 first for a smooth change.
    ramp_s : float
        Length of the linear ramp, s; 0 switches at once (``"step"``).

    Returns
    -------
    ShapeSchedule
        Continuous in value at ``t`` (the rates jump, as with any new ramp).

    Raises
    ------
    ValueError
        If the targets make an invalid schedule (the message names the field).
    """
    if not (math.isfinite(ramp_s) and ramp_s >= 0.0):
        raise ValueError(f"ramp_s must be a finite number >= 0, got {ramp_s!r}")
    st = shape_state(schedule, t)

    def pick(target: float | None, now: float) -> float:
        return now if target is None else float(target)

    return ShapeSchedule(
        a_i=st.a, a_f=pick(a, st.a), b_i=st.b, b_f=pick(b, st.b), m_i=st.m, m_f=pick(m, st.m),
        star_offset_i=st.star_offset, star_offset_f=pick(star_offset, st.star_offset),
        star_lobes=schedule.star_lobes if star_lobes is None else int(star_lobes),
        tau=ramp_s if ramp_s > 0.0 else 1.0, t0=t,
        profile="linear" if ramp_s > 0.0 else "step",
        center_x=pick(center_x, st.center[0]), center_y=pick(center_y, st.center[1]),
        center_vx=schedule.center_vx, center_vy=schedule.center_vy,
        rotation=pick(rotation, st.rotation), rotation_rate=schedule.rotation_rate,
    )


@dataclass(frozen=True)
class ShapeServerConfig:
    """Settings of the shape server.

    Attributes
    ----------
    schedule : ShapeSchedule
        Initial schedule (a scenario preset's).
    team, connect : str
        Key namespace and router endpoint.
    period_s : float
        Period of the republication, s.
    lease_ms : int
        Zenoh transport lease, ms.
    robots : int
        Team size assumed for the feasibility check until a tick tells the real one.
    radius : float
        Robot footprint radius, m, for the feasibility check.
    """

    schedule: ShapeSchedule
    team: str = keys.DEFAULT_TEAM
    connect: str = "tcp/127.0.0.1:7447"
    period_s: float = 1.0
    lease_ms: int = DEFAULT_LEASE_MS
    robots: int = 21
    radius: float = RobotParams().radius

    def __post_init__(self) -> None:
        keys.validate_team(self.team)
        validate_endpoint(self.connect)
        if not (math.isfinite(self.period_s) and 0.01 <= self.period_s <= 3600.0):
            raise ValueError(f"ShapeServerConfig.period_s must be in [0.01, 3600], "
                             f"got {self.period_s!r}")


#: Ticks the shape server's ring holds between two looks at it.
TICK_RING = 1024
#: The longest time between two looks at the ring, s: with TICK_RING it holds 10,000 ticks
#: a second, several times the fastest lockstep team (one robot, about 2,000 a second), so
#: every tick, a malformed one too, is decoded and a malformed one counted.
TICK_DRAIN_S = 0.1


class _Server:
    def __init__(self, config: ShapeServerConfig, session: zenoh.Session) -> None:
        c = self.config = config
        self.lock = threading.Lock()
        self.schedule = c.schedule
        self.seq = 0
        self.team_time = 0.0
        self.robots = c.robots
        self.drops = DropCounter(_log)
        #: World ticks the ring overwrote before they were read (a gap in ``k``); they are
        #: counted and logged, never lost silently.
        self.unread = DropCounter(_log)
        self._last_k: int | None = None
        self.pub = session.declare_publisher(keys.shape_key(c.team))
        #: The ticks wait in zenoh's ring (no Python runs per tick) until a retarget needs
        #: the team's time or the next republication (:meth:`_team_clock`).
        self.ticks = session.declare_subscriber(keys.tick_key(c.team),
                                                zenoh.handlers.RingChannel(TICK_RING))
        self.entities = [
            session.declare_queryable(keys.shape_key(c.team), self._on_get),
            session.declare_queryable(keys.shape_set_key(c.team), self._on_set),
            self.ticks,
        ]

    def payload(self) -> bytes:
        with self.lock:
            return schema.encode_shape(schema.ShapeMsg(self.seq, time.time(), self.schedule))

    def publish(self) -> None:
        self.pub.put(self.payload())

    def _on_get(self, query: zenoh.Query) -> None:
        query.reply(keys.shape_key(self.config.team), self.payload())

    def _team_clock(self) -> None:
        """Take the ticks waiting: the newest valid one is the team's time and size.

        Hold ``lock``. Each waiting tick is decoded, so that a malformed one is dropped and
        counted. The ring keeps the newest :data:`TICK_RING`; if it overwrote world ticks
        (a gap in their ``k``), they are counted as unread on ``tick (ring full)``.
        """
        while (sample := self.ticks.try_recv()) is not None:
            tick = decode_or_drop(schema.decode_tick, sample.payload.to_bytes(), self.drops,
                                  "tick")
            if tick is not None:
                last = self._last_k
                if last is not None and tick.k > last + 1:
                    self.unread.reject("tick (ring full)",
                                       f"ticks {last + 1}-{tick.k - 1} were overwritten "
                                       "before the shape server read them",
                                       count=tick.k - last - 1)
                self._last_k = tick.k
                self.team_time = tick.t
                self.robots = tick.robots

    def take_ticks(self) -> None:
        """Read the ticks waiting (the main loop's look every :data:`TICK_DRAIN_S`)."""
        with self.lock:
            self._team_clock()

    def republish(self) -> None:
        """Catch up with the team's clock, then publish the shape (the periodic republication)."""
        with self.lock:
            self._team_clock()
        self.publish()

    def _on_set(self, query: zenoh.Query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        try:
            req = schema.decode_shape_set(raw)
            with self.lock:
                self._team_clock()
                new = retarget(self.schedule, self.team_time, a=req.a, b=req.b, m=req.m,
                               star_offset=req.star_offset, ramp_s=req.ramp_s,
                               center_x=req.center_x, center_y=req.center_y,
                               rotation=req.rotation, star_lobes=req.star_lobes)
                self.schedule, self.seq = new, self.seq + 1
        except ValueError as exc:  # SchemaError or an invalid target
            self.drops.reject("shape/set", exc)
            query.reply_err(str(exc).encode())
            return
        _log.info("new schedule seq %d at t=%.3f s: %s", self.seq, new.t0, new)
        report = spacing_report(new, max(self.robots, 1), t_from=new.t0,
                                t_to=new.t0 + (new.tau if new.profile != "step" else 0.0),
                                radius=self.config.radius)
        warning = None if report.feasible else report.warning()
        if warning is not None:
            _log.warning("shape seq %d: %s", self.seq, warning)
        payload = self.payload()
        self.pub.put(payload)
        query.reply(keys.shape_set_key(self.config.team), payload,
                    attachment=None if warning is None else warning.encode())


def run_shape_server(config: ShapeServerConfig, *, stop: threading.Event | None = None) -> int:
    """Serve the shape until ``stop`` is set (or SIGTERM/SIGINT in the main thread).

    Returns
    -------
    int
        Process exit code, 0 on a clean stop.
    """
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    c = config
    with open_client(c.connect, lease_ms=c.lease_ms) as session:
        server = _Server(c, session)
        token = session.liveliness().declare_token(keys.alive_key(c.team, "shape", 0))
        drain = min(c.period_s, TICK_DRAIN_S)
        try:
            next_publish = time.monotonic()
            while True:
                if time.monotonic() >= next_publish:
                    server.republish()
                    next_publish = max(next_publish + c.period_s, time.monotonic())
                else:
                    server.take_ticks()
                if stop.wait(max(0.0, min(drain, next_publish - time.monotonic()))):
                    break
        finally:
            try:  # the ticks that came since the last look: a malformed one is counted
                server.take_ticks()  # and logged before exit
            finally:
                token.undeclare()
    return 0
