"""What the console knows about a team, built from the bus messages it receives.

:class:`TeamView` holds the latest state, command and health report of every robot, the
shape schedule, the team clock, the stop state and the liveliness tokens. The bridge
feeds it decoded messages from zenoh's threads; :meth:`TeamView.snapshot` turns it into
one JSON-ready frame for the browser. The target curve and the slots are computed here
with the core's own shape functions (one implementation of the superellipse).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_agent.bus import schema
from swarm_agent.bus.keys import parse_alive_key
from swarm_agent.core import ShapeSchedule, pairwise_distances, shape_state, slots

__all__ = ["CURVE_POINTS", "TRAIL_POINTS", "TRAIL_STEP_M", "TeamView"]

#: Points of the drawn target curve.
CURVE_POINTS = 180
#: Positions kept per robot for its trail, each at least TRAIL_STEP_M from the last.
TRAIL_POINTS = 30
TRAIL_STEP_M = 0.03
#: A task "acts" when its wheel contribution exceeds this, m/s (as world_sim.summary).
_ACTIVITY = 1e-9
_SCALE_FLOOR = 0.05  # ControllerParams.scale_floor's default: the slot map the agents use


def _r(x: float, nd: int = 3) -> float | None:
    """Round for the wire (mm for metres); None where not finite (JSON has no NaN)."""
    return round(float(x), nd) if math.isfinite(x) else None


@dataclass
class _Robot:
    rid: int
    state: schema.StateMsg | None = None
    state_recv: float = -math.inf
    cmd: schema.CmdMsg | None = None
    cmd_recv: float = -math.inf
    health: schema.HealthMsg | None = None
    trail: deque[tuple[float, float]] = field(
        default_factory=lambda: deque(maxlen=TRAIL_POINTS))
    saturated_before: bool = False
    saturation_events: int = 0


class TeamView:
    """Thread-safe aggregate of one team's bus traffic.

    Parameters
    ----------
    team : str
        Team namespace (shown on the page).
    stale_s : float
        A robot whose latest state is older than this (on this process's clock) is stale.
    clock : callable, optional
        Monotonic clock, s (tests pass their own).
    """

    def __init__(self, team: str, *, stale_s: float = 0.5,
                 clock: Any = time.monotonic) -> None:
        self.team = team
        self.stale_s = stale_s
        self._clock = clock
        self._lock = threading.Lock()
        self._robots: dict[int, _Robot] = {}
        self._alive: set[str] = set()
        self._shape: schema.ShapeMsg | None = None
        self._tick: schema.TickMsg | None = None
        self._stop: schema.StopMsg | None = None
        self._drops = 0
        self._forged: dict[str, int] = {}  # per key: bodies naming another robot
        self.version = 0  # grows on every accepted message; the server sends on change

    # ------------------------------------------------------------------ feeding

    def _robot(self, rid: int) -> _Robot:
        r = self._robots.get(rid)
        if r is None:
            r = self._robots[rid] = _Robot(rid)
        return r

    def on_state(self, rid: int, msg: schema.StateMsg) -> None:
        """Robot ``rid``'s state (``robot/{rid}/state``: the id comes from the key)."""
        with self._lock:
            r = self._robot(rid)
            last = r.trail[-1] if r.trail else None
            x, y = round(msg.q[0], 3), round(msg.q[1], 3)  # finite (validated); sent often
            if last is None or math.dist(last, (x, y)) >= TRAIL_STEP_M:
                r.trail.append((x, y))
            r.state, r.state_recv = msg, self._clock()
            self.version += 1

    def on_cmd(self, rid: int, msg: schema.CmdMsg) -> None:
        """Robot ``rid``'s command and diagnostics (``robot/{rid}/cmd``)."""
        with self._lock:
            r = self._robot(rid)
            new_k = r.cmd is None or msg.k != r.cmd.k
            r.cmd, r.cmd_recv = msg, self._clock()
            sat = bool(msg.diag is not None and msg.diag.saturated)
            if new_k and sat and not r.saturated_before:
                r.saturation_events += 1
            if new_k:
                r.saturated_before = sat
            self.version += 1

    def on_health(self, rid: int, msg: schema.HealthMsg) -> None:
        """Robot ``rid``'s health report (``robot/{rid}/diag``)."""
        if msg.role != "agent":
            return
        with self._lock:
            self._robot(rid).health = msg
            self.version += 1

    def on_shape(self, msg: schema.ShapeMsg) -> None:
        """The shape schedule; an older ``seq`` than the one held is ignored."""
        with self._lock:
            if self._shape is None or msg.seq >= self._shape.seq:
                self._shape = msg
                self.version += 1

    def on_tick(self, msg: schema.TickMsg) -> None:
        """The team clock."""
        with self._lock:
            self._tick = msg
            self.version += 1

    def on_stop(self, msg: schema.StopMsg) -> None:
        """The team's emergency stop (as any receiver latches it)."""
        with self._lock:
            self._stop = msg
            self.version += 1

    def on_alive(self, key: str, alive: bool) -> None:
        """A liveliness token appeared or went away."""
        if parse_alive_key(key) is None:
            return
        with self._lock:
            (self._alive.add if alive else self._alive.discard)(key)
            self.version += 1

    def on_drop(self) -> None:
        """A message that failed validation (counted, shown on the page)."""
        with self._lock:
            self._drops += 1

    def on_forged(self, key: str) -> None:
        """A message on ``key`` whose body names another robot (dropped, counted per key)."""
        with self._lock:
            self._forged[key] = self._forged.get(key, 0) + 1
            self._drops += 1
            self.version += 1

    def reset(self) -> None:
        """Forget every robot (a new team started under the same name)."""
        with self._lock:
            self._robots.clear()
            self._tick = None
            self.version += 1

    # ------------------------------------------------------------------ reading

    def alive_ids(self, role: str) -> set[str]:
        """Ids of the live tokens of ``role``."""
        with self._lock:
            keys = set(self._alive)
        return {p[2] for p in map(parse_alive_key, keys) if p is not None and p[1] == role}

    def schedule(self) -> ShapeSchedule | None:
        """The latest schedule, if any."""
        with self._lock:
            return None if self._shape is None else self._shape.schedule

    def snapshot(self) -> dict[str, Any]:
        """One frame for the page (JSON-ready: no NaN, floats rounded to 1 mm / 1 mrad)."""
        with self._lock:
            now = self._clock()
            robots = sorted(self._robots.values(), key=lambda r: r.rid)
            shape, tick, stop = self._shape, self._tick, self._stop
            alive = set(self._alive)
            rows = [self._robot_row(r, now, alive) for r in robots]
            sat_events = sum(r.saturation_events for r in robots)
            drops, forged = self._drops, dict(self._forged)
        t = tick.t if tick is not None else max(
            (r.state.t for r in robots if r.state is not None), default=0.0)
        frame: dict[str, Any] = {
            "team": self.team, "t": _r(t), "k": None if tick is None else tick.k,
            "mode": None if tick is None else tick.mode,
            "final": bool(tick is not None and tick.final),
            "robots_expected": None if tick is None else tick.robots,
            "estop": bool(stop is not None and stop.engaged),
            "estop_source": None if stop is None else stop.source,
            "processes": {
                "world": any(k.endswith("/alive/world/0") for k in alive),
                "shape": any(k.endswith("/alive/shape/0") for k in alive),
                "agents": sum("/alive/agent/" in k for k in alive),
            },
            "drops": drops, "forged": forged, "robots": rows, "shape": None, "curve": [],
        }
        if shape is not None:
            frame["shape"], frame["curve"] = self._shape_info(shape, t)
            self._fill_slots(rows, shape.schedule, t)
        frame["metrics"] = self._metrics(rows, sat_events)
        return frame

    def _robot_row(self, r: _Robot, now: float, alive: set[str]) -> dict[str, Any]:
        st, cmd = r.state, r.cmd
        g = cmd.diag if cmd is not None else None
        counters = r.health.counters if r.health is not None else {}
        row: dict[str, Any] = {
            "id": r.rid,
            "alive": f"swarm/{self.team}/alive/agent/{r.rid}" in alive,
            "stale": now - r.state_recv > self.stale_s,
            "pose": None if st is None else [_r(st.q[0]), _r(st.q[1]), _r(st.q[2])],
            "phi": None if st is None else st.phi,
            "trail": list(r.trail),
            "wheels": None if cmd is None else [_r(cmd.wheels[0]), _r(cmd.wheels[1])],
            "cmd_stale": now - r.cmd_recv > self.stale_s,
            "saturated": bool(g is not None and g.saturated),
            "tasks": None if g is None else [
                bool(g.task1_active), g.contrib[1] > _ACTIVITY, g.contrib[2] > _ACTIVITY],
            "slot": None if g is None or not all(map(math.isfinite, g.q_d)) else [
                _r(g.q_d[0]), _r(g.q_d[1]), _r(g.q_d[2])],
            "estop": counters.get("estop"),
            "saturation_events": r.saturation_events,
            # for the robot's detail on the page: gains, message ages and health
            "gains": None if g is None else [_r(x, 4) for x in (*g.lam2, *g.lam3)],
            "age_s": _r(now - r.state_recv, 2), "cmd_age_s": _r(now - r.cmd_recv, 2),
            "health": None if r.health is None else {
                "drops": sum(r.health.drops.values()), "mode": r.health.mode,
                "shape_stale": counters.get("shape_stale")},
        }
        return row

    @staticmethod
    def _shape_info(shape: schema.ShapeMsg, t: float) -> tuple[dict[str, Any], list[Any]]:
        s = shape.schedule
        st = shape_state(s, t)
        phi = np.linspace(0.0, 2.0 * np.pi, CURVE_POINTS + 1)
        pos = slots(st, phi, scale_floor=_SCALE_FLOOR).pos
        curve = [[_r(x), _r(y)] for x, y in pos]
        info = {
            "seq": shape.seq, "a": _r(st.a), "b": _r(st.b), "m": _r(st.m, 4),
            "star_offset": _r(st.star_offset), "star_lobes": st.star_lobes,
            "center": [_r(st.center[0]), _r(st.center[1])], "rotation": _r(st.rotation, 4),
            "target": {"a": s.a_f, "b": s.b_f, "m": s.m_f, "star_offset": s.star_offset_f},
            "profile": s.profile, "t0": s.t0, "tau": s.tau,
        }
        return info, curve

    @staticmethod
    def _fill_slots(rows: list[dict[str, Any]], s: ShapeSchedule, t: float) -> None:
        """Slots of robots without diagnostics, from the schedule at their slot angle."""
        todo = [row for row in rows if row["slot"] is None and row["phi"] is not None]
        if not todo:
            return
        phi = np.array([row["phi"] for row in todo])
        ss = slots(shape_state(s, t), phi, scale_floor=_SCALE_FLOOR)
        for row, p, th in zip(todo, ss.pos, ss.theta, strict=True):
            row["slot"] = [_r(p[0]), _r(p[1]), _r(th)]

    @staticmethod
    def _metrics(rows: list[dict[str, Any]], sat_events: int) -> dict[str, Any]:
        live = [r for r in rows if r["pose"] is not None and not r["stale"]]
        errs = [math.hypot(r["pose"][0] - r["slot"][0], r["pose"][1] - r["slot"][1])
                for r in live if r["slot"] is not None]
        pos = np.array([r["pose"][:2] for r in live], dtype=float).reshape(-1, 2)
        min_sep = float(pairwise_distances(pos).min()) if len(pos) >= 2 else math.inf
        return {
            "robots": len(rows), "live": len(live),
            "mean_slot_error": _r(float(np.mean(errs))) if errs else None,
            "max_slot_error": _r(max(errs)) if errs else None,
            "min_separation": _r(min_sep),
            "saturated_now": sum(r["saturated"] for r in rows),
            "saturation_events": sat_events,
        }

