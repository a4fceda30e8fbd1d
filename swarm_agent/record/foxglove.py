"""A team's bus traffic as Foxglove channels, each with a schema that declares its fields.

:class:`TeamChannels` turns the team's bus messages (a key and its msgpack payload) into
:class:`Record` s: a topic, its schema and message encoding, and the encoded message. Two
sinks take them: the MCAP writer of ``swarm record`` / ``swarm export``
(:mod:`.mcap_io`) and the live WebSocket server of ``swarm foxglove`` (:mod:`.live_foxglove`),
so a recording and the live view carry the same channels.

==========================  =====================  ==============================================
topic                       schema (encoding)      fields
==========================  =====================  ==============================================
``/team/scene``             foxglove.SceneUpdate   robot footprints (disc, heading arrow, id label),
                            (protobuf)             slots, the target curve, the trails, ``world``
``/team/poses``             foxglove.PosesInFrame  every robot's pose
``/robot/{i}/pose``         foxglove.PoseInFrame   robot i's true pose
``/robot/{i}/slot``         foxglove.PoseInFrame   its slot pose
``/robot/{i}/slot_error``   swarm.SlotError        ``t``, ``slot_error``, ``ex``, ``ey`` (m)
``/robot/{i}/wheels``       swarm.Wheels           ``t``, ``v_l``, ``v_r``, ``limit`` (m/s),
                                                   ``saturated``
``/robot/{i}/tasks``        swarm.TaskActivity     ``t``, ``task1_active``, ``task2_m_s``,
                                                   ``task3_m_s``, ``task1_m_s``
``/robot/{i}/gains``        swarm.Gains            ``t``, ``lam2_x`` ... ``lam3_theta``
``/robot/{i}/diag``         swarm.RobotDiag        all of a command's diagnostics
``/robot/{i}/health``       swarm.Health           the agent's health report
``/team/metrics``           swarm.TeamMetrics      ``t``, ``k``, ``robots``, ``mean_slot_error``,
                                                   ``max_slot_error``, ``min_separation``
``/team/shape``             swarm.Shape            the schedule and its ``seq``
``/team/stop``              swarm.Stop             ``engaged``, ``source``, ``reason``
``swarm/{team}/...``        swarm.bus.{channel}    the raw bus message (msgpack, its map's fields
                            (jsonschema)           declared); ``swarm replay`` publishes these
==========================  =====================  ==============================================

The ``swarm.*`` schemas are JSON Schemas with every property declared, so Foxglove's Plot
panel offers each field by name (``/robot/3/wheels.v_l``). The ``foxglove.*`` ones are
foxglove-sdk's own protobuf schemas and messages (the ``foxglove`` extra); without it
those four topics are left out and the rest is written as before.

A robot's identity is the id in the key, never the body's (:func:`.mcap_io.decode_key`).
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from swarm_agent.bus import schema
from swarm_agent.core import RobotParams, pairwise_distances, shape_state, slots

__all__ = ["FRAME", "JSON_SCHEMAS", "RAW_SCHEMAS", "Record", "SchemaDef", "TeamChannels",
           "have_sdk"]

#: The fixed frame every pose is given in.
FRAME = "world"
_CURVE_POINTS = 120
_SCALE_FLOOR = 0.05  # ControllerParams.scale_floor's default: the slot map the agents use
_TRAIL_POINTS = 60
_TRAIL_STEP_M = 0.05
_ACTIVITY = 1e-9  # a task acts when its contribution exceeds this, m/s (world_sim.summary)


class SchemaDef(NamedTuple):
    """A schema as MCAP and the WebSocket protocol carry it."""

    name: str
    encoding: str
    data: bytes


class Record(NamedTuple):
    """One message for a sink: topic, schema, message encoding and the encoded bytes."""

    topic: str
    schema: SchemaDef
    message_encoding: str
    data: bytes


_NUM = {"type": "number"}
_OPT = {"type": ["number", "null"]}  # JSON has no NaN: a non-finite value travels as null
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


def _obj(required: tuple[str, ...] = (), **props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": list(required),
            "additionalProperties": False}


def _arr(item: dict[str, Any], n: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": item}
    if n is not None:
        out.update(minItems=n, maxItems=n)
    return out


_COUNTS = {"type": "object", "additionalProperties": _INT}
_ROBOT_HEAD = {"t": _NUM, "k": _INT}

#: JSON Schemas of the derived ``swarm.*`` channels, by schema name.
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "swarm.SlotError": _obj(("t", "k", "slot_error"), **_ROBOT_HEAD, slot_error=_NUM, ex=_NUM,
                            ey=_NUM),
    "swarm.Wheels": _obj(("t", "k", "v_l", "v_r", "limit"), **_ROBOT_HEAD, v_l=_NUM, v_r=_NUM,
                         limit=_NUM, saturated=_BOOL),
    "swarm.TaskActivity": _obj(("t", "k"), **_ROBOT_HEAD, task1_active=_BOOL, task1_m_s=_OPT,
                               task2_m_s=_OPT, task3_m_s=_OPT, task2_active=_BOOL,
                               task3_active=_BOOL),
    "swarm.Gains": _obj(("t", "k"), **_ROBOT_HEAD, **{
        f"lam{j}_{c}": _OPT for j in (2, 3) for c in ("x", "y", "theta")}),
    "swarm.RobotDiag": _obj(
        ("k", "t", "v_l", "v_r", "drops"), k=_INT, t=_NUM, v_l=_NUM, v_r=_NUM, drops=_INT,
        x=_NUM, y=_NUM, theta=_NUM, x_d=_OPT, y_d=_OPT, theta_d=_OPT,
        sigma2_err=_arr(_OPT, 3), sigma3_err=_arr(_OPT, 3), lam2=_arr(_OPT, 3),
        lam3=_arr(_OPT, 3), contrib=_arr(_OPT, 3), task1_active=_BOOL, saturated=_BOOL,
        invalid=_BOOL, raw_peak=_OPT, slot_error=_NUM),
    "swarm.Health": _obj(("role", "mode", "drops", "counters", "timing"), role=_STR,
                         mode=_STR, drops=_COUNTS, counters=_COUNTS,
                         timing={"type": "object", "additionalProperties": _OPT}),
    "swarm.TeamMetrics": _obj(("k", "t", "robots"), k=_INT, t=_NUM, robots=_INT,
                              min_separation=_NUM, mean_slot_error=_NUM,
                              max_slot_error=_NUM),
    "swarm.Shape": _obj(("seq", "schedule"), seq=_INT,
                        schedule={"type": "object", "additionalProperties": {
                            "type": ["number", "string", "integer"]}}),
    "swarm.Stop": _obj(("engaged", "source", "reason"), engaged=_BOOL, source=_STR,
                       reason=_STR),
}

_HEAD = {"v": _INT, "id": _INT, "k": _INT, "t_s": _NUM, "stamp_s": _NUM}
_READING = {"found": _BOOL, "x_m": _OPT, "y_m": _OPT, "range_m": _NUM}
#: JSON Schemas of the raw bus messages (the decoded msgpack map of each channel).
RAW_SCHEMAS: dict[str, dict[str, Any]] = {
    "state": {**_obj(tuple(_HEAD), **_HEAD, x_m=_NUM, y_m=_NUM, theta_rad=_NUM, v_l_m_s=_NUM,
                     v_r_m_s=_NUM, phi_rad=_NUM,
                     sensed=_obj(("found", "range_m"), **_READING)),
              "additionalProperties": True},
    "sensed": {**_obj(tuple(_HEAD), **_HEAD, **_READING), "additionalProperties": True},
    "cmd": {**_obj(tuple(_HEAD), **_HEAD, v_l_m_s=_NUM, v_r_m_s=_NUM, drops=_INT,
                   diag={"type": "object"}), "additionalProperties": True},
    "diag": {**_obj(("v", "id", "role"), v=_INT, id=_INT, role=_STR, stamp_s=_NUM, zid=_STR,
                    mode=_STR, drops=_COUNTS, counters=_COUNTS,
                    timing={"type": "object", "additionalProperties": _OPT}),
             "additionalProperties": True},
    "shape": {**_obj(("v", "seq", "schedule"), v=_INT, seq=_INT, stamp_s=_NUM,
                     schedule={"type": "object"}), "additionalProperties": True},
    "tick": {**_obj(("v", "k", "t_s"), v=_INT, k=_INT, t_s=_NUM, stamp_s=_NUM, dt_s=_NUM,
                    mode=_STR, robots=_INT, final=_BOOL), "additionalProperties": True},
    "stop": {**_obj(("v", "engaged"), v=_INT, engaged=_BOOL, stamp_s=_NUM, source=_STR,
                    reason=_STR), "additionalProperties": True},
}


def _json_schema(name: str, body: dict[str, Any]) -> SchemaDef:
    return SchemaDef(name, "jsonschema", json.dumps(body, sort_keys=True).encode())


_JSON_DEFS = {name: _json_schema(name, body) for name, body in JSON_SCHEMAS.items()}
_RAW_DEFS = {ch: _json_schema(f"swarm.bus.{ch}", body) for ch, body in RAW_SCHEMAS.items()}


def have_sdk() -> bool:
    """Whether foxglove-sdk (the ``foxglove`` extra) is installed."""
    try:
        import foxglove.messages  # noqa: F401
    except ImportError:
        return False
    return True


def _fin(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass
class _Robot:
    state: schema.StateMsg | None = None
    cmd: schema.CmdMsg | None = None
    trail: deque[tuple[float, float]] | None = None


class TeamChannels:
    """The Foxglove channels of one team, fed with decoded bus messages.

    Parameters
    ----------
    robot : RobotParams, optional
        Footprint diameter and wheel-speed limit (the 2200 mm/s of the paper's robots).
    raw : bool
        Also return each raw bus message (for MCAP; the live server leaves them out).
    """

    def __init__(self, *, robot: RobotParams | None = None, raw: bool = True) -> None:
        self.robot = robot or RobotParams()
        self.raw = raw
        self.sdk = have_sdk()
        self._robots: dict[int, _Robot] = {}
        self._shape: schema.ShapeMsg | None = None
        self._fx: Any = None
        if self.sdk:
            from foxglove import messages as fx

            self._fx = fx
            self._fx_defs = {cls.__name__: SchemaDef(s.name, s.encoding, bytes(s.data))
                             for cls in (fx.PoseInFrame, fx.PosesInFrame, fx.SceneUpdate)
                             for s in (cls.get_schema(),)}

    # ------------------------------------------------------------------ helpers

    def _robot(self, rid: int) -> _Robot:
        r = self._robots.get(rid)
        if r is None:
            r = self._robots[rid] = _Robot(trail=deque(maxlen=_TRAIL_POINTS))
        return r

    @staticmethod
    def _json(topic: str, name: str, body: dict[str, Any]) -> Record:
        return Record(topic, _JSON_DEFS[name], "json", json.dumps(body, allow_nan=False).encode())

    def _proto(self, topic: str, msg: Any) -> Record:
        return Record(topic, self._fx_defs[type(msg).__name__], "protobuf", msg.encode())

    def _pose(self, x: float, y: float, theta: float, z: float = 0.0) -> Any:
        fx = self._fx
        return fx.Pose(position=fx.Vector3(x=x, y=y, z=z),
                       orientation=fx.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0),
                                                 w=math.cos(theta / 2.0)))

    def _stamp(self, t_ns: int) -> Any:
        return self._fx.Timestamp(int(t_ns // 1_000_000_000), int(t_ns % 1_000_000_000))

    def _pose_in_frame(self, topic: str, t_ns: int, q: tuple[float, float, float]) -> Record:
        fx = self._fx
        return self._proto(topic, fx.PoseInFrame(timestamp=self._stamp(t_ns), frame_id=FRAME,
                                                 pose=self._pose(*q)))

    def channels(self, robots: int) -> list[tuple[str, SchemaDef, str]]:
        """``(topic, schema, message encoding)`` of every derived channel of robots ``0..robots-1``.

        The channels :meth:`records` can produce for the team, less the raw ones: a live
        server creates them before any client connects (foxglove-sdk advertises a channel
        created while a client is connected before it can serve a subscription to it).
        """
        def js(name: str) -> tuple[SchemaDef, str]:
            return _JSON_DEFS[name], "json"

        per_robot = [("wheels", js("swarm.Wheels")), ("tasks", js("swarm.TaskActivity")),
                     ("gains", js("swarm.Gains")), ("slot_error", js("swarm.SlotError")),
                     ("diag", js("swarm.RobotDiag")), ("health", js("swarm.Health"))]
        team = [("/team/shape", js("swarm.Shape")), ("/team/stop", js("swarm.Stop")),
                ("/team/metrics", js("swarm.TeamMetrics"))]
        if self.sdk:  # the foxglove message types, protobuf
            pb = {k: (v, "protobuf") for k, v in self._fx_defs.items()}
            per_robot += [("pose", pb["PoseInFrame"]), ("slot", pb["PoseInFrame"])]
            team += [("/team/poses", pb["PosesInFrame"]), ("/team/scene", pb["SceneUpdate"])]
        out = [(topic, sd, enc) for topic, (sd, enc) in team]
        out += [(f"/robot/{i}/{ch}", sd, enc) for i in range(robots) for ch, (sd, enc) in per_robot]
        return out

    # ------------------------------------------------------------------ messages

    def records(self, key: str, channel: str, rid: int | None, msg: Any, payload: bytes,
                t_ns: int) -> list[Record]:
        """The records of one valid bus message (decoded by :func:`.mcap_io.decode_key`)."""
        out = [Record(key, _RAW_DEFS[channel], "msgpack", bytes(payload))] if self.raw else []
        if channel == "state" and rid is not None:
            r = self._robot(rid)
            r.state = msg
            x, y = float(msg.q[0]), float(msg.q[1])
            if r.trail is not None and (not r.trail or math.dist(r.trail[-1], (x, y))
                                        >= _TRAIL_STEP_M):
                r.trail.append((x, y))
            if self.sdk:
                out.append(self._pose_in_frame(f"/robot/{rid}/pose", t_ns, msg.q))
        elif channel == "cmd" and rid is not None:
            out += self._cmd(rid, msg, t_ns)
        elif channel == "diag" and rid is not None:
            out.append(self._json(f"/robot/{rid}/health", "swarm.Health", {
                "role": msg.role, "mode": msg.mode, "drops": msg.drops,
                "counters": msg.counters,
                "timing": {k: _fin(v) for k, v in msg.timing.items()}}))
        elif channel == "shape":
            self._shape = msg
            out.append(self._json("/team/shape", "swarm.Shape",
                                  {"seq": msg.seq, "schedule": msg.schedule.to_dict()}))
        elif channel == "tick":
            out += self._tick(msg, t_ns)
        elif channel == "stop":
            out.append(self._json("/team/stop", "swarm.Stop", {
                "engaged": msg.engaged, "source": msg.source, "reason": msg.reason}))
        return out

    def _cmd(self, rid: int, c: schema.CmdMsg, t_ns: int) -> list[Record]:
        r = self._robot(rid)
        r.cmd = c
        st = r.state
        head = {"t": c.t, "k": c.k}
        g = c.diag
        out = [self._json(f"/robot/{rid}/wheels", "swarm.Wheels", {
            **head, "v_l": c.wheels[0], "v_r": c.wheels[1],
            "limit": self.robot.wheel_max_speed,
            **({} if g is None else {"saturated": bool(g.saturated)})})]
        body: dict[str, Any] = {"k": c.k, "t": c.t, "v_l": c.wheels[0], "v_r": c.wheels[1],
                                "drops": c.drops}
        if st is not None:
            body.update(x=st.q[0], y=st.q[1], theta=st.q[2])
        if g is not None:
            body.update(
                x_d=_fin(g.q_d[0]), y_d=_fin(g.q_d[1]), theta_d=_fin(g.q_d[2]),
                sigma2_err=[_fin(v) for v in g.sigma2_err],
                sigma3_err=[_fin(v) for v in g.sigma3_err],
                lam2=[_fin(v) for v in g.lam2], lam3=[_fin(v) for v in g.lam3],
                contrib=[_fin(v) for v in g.contrib], task1_active=bool(g.task1_active),
                saturated=bool(g.saturated), invalid=bool(g.invalid),
                raw_peak=_fin(g.raw_peak))
            contrib = [_fin(v) for v in g.contrib]
            out.append(self._json(f"/robot/{rid}/tasks", "swarm.TaskActivity", {
                **head, "task1_active": bool(g.task1_active), "task1_m_s": contrib[0],
                "task2_m_s": contrib[1], "task3_m_s": contrib[2],
                "task2_active": bool(g.contrib[1] > _ACTIVITY),
                "task3_active": bool(g.contrib[2] > _ACTIVITY)}))
            out.append(self._json(f"/robot/{rid}/gains", "swarm.Gains", {
                **head, **{f"lam{j}_{n}": _fin(v) for j, lam in ((2, g.lam2), (3, g.lam3))
                           for n, v in zip(("x", "y", "theta"), lam, strict=True)}}))
            if st is not None and all(map(math.isfinite, g.q_d[:2])):
                ex, ey = st.q[0] - g.q_d[0], st.q[1] - g.q_d[1]
                body["slot_error"] = math.hypot(ex, ey)
                out.append(self._json(f"/robot/{rid}/slot_error", "swarm.SlotError", {
                    **head, "slot_error": body["slot_error"], "ex": ex, "ey": ey}))
            if self.sdk and all(map(math.isfinite, g.q_d)):
                out.append(self._pose_in_frame(f"/robot/{rid}/slot", t_ns, g.q_d))
        out.append(self._json(f"/robot/{rid}/diag", "swarm.RobotDiag", body))
        return out

    def _tick(self, tick: schema.TickMsg, t_ns: int) -> list[Record]:
        items = [(i, r.state) for i, r in sorted(self._robots.items()) if r.state is not None]
        if not items:
            return []
        states = [s for _, s in items]
        metrics: dict[str, Any] = {"k": tick.k, "t": tick.t, "robots": len(states)}
        pos = np.array([s.q[:2] for s in states])
        if len(states) >= 2:
            metrics["min_separation"] = float(pairwise_distances(pos).min())
        curve = mine = None
        if self._shape is not None:
            st = shape_state(self._shape.schedule, tick.t)
            curve = slots(st, np.linspace(0.0, 2 * np.pi, _CURVE_POINTS + 1),
                          scale_floor=_SCALE_FLOOR).pos
            mine = slots(st, np.array([s.phi for s in states]), scale_floor=_SCALE_FLOOR).pos
            err = np.hypot(*(pos - mine).T)
            metrics.update(mean_slot_error=float(err.mean()), max_slot_error=float(err.max()))
        out = [self._json("/team/metrics", "swarm.TeamMetrics", metrics)]
        if self.sdk:
            fx = self._fx
            out.append(self._proto("/team/poses", fx.PosesInFrame(
                timestamp=self._stamp(t_ns), frame_id=FRAME,
                poses=[self._pose(*s.q) for s in states])))
            out.append(self._proto("/team/scene", self._scene(t_ns, items, curve, mine)))
        return out

    def _scene(self, t_ns: int, items: list[tuple[int, schema.StateMsg]],
               curve: Any, mine: Any) -> Any:
        fx = self._fx
        stamp = self._stamp(t_ns)
        d = 2.0 * self.robot.radius  # the footprint's diameter
        blue, green = fx.Color(r=0.12, g=0.53, b=0.9, a=1.0), fx.Color(r=0.26, g=0.63, b=0.28,
                                                                           a=1.0)

        def entity(ident: str, **prims: Any) -> Any:
            return fx.SceneEntity(timestamp=stamp, frame_id=FRAME, id=ident, **prims)

        def line(points: Any, kind: Any, color: Any, width: float) -> Any:
            return fx.LinePrimitive(type=kind, pose=self._pose(0.0, 0.0, 0.0),
                                    thickness=width, points=[
                                        fx.Point3(x=float(x), y=float(y), z=0.0)
                                        for x, y in points], color=color)

        entities = [
            entity("robots",
                   cylinders=[fx.CylinderPrimitive(pose=self._pose(*s.q), size=fx.Vector3(
                       x=d, y=d, z=0.05), bottom_scale=1.0, top_scale=1.0, color=blue)
                       for _, s in items],
                   arrows=[fx.ArrowPrimitive(pose=self._pose(*s.q, z=0.06),
                                             shaft_length=0.6 * d, shaft_diameter=0.1 * d,
                                             head_length=0.3 * d, head_diameter=0.25 * d,
                                             color=fx.Color(r=1.0, g=1.0, b=1.0, a=1.0))
                           for _, s in items],
                   texts=[fx.TextPrimitive(pose=self._pose(s.q[0] + 0.6 * d, s.q[1] + 0.6 * d,
                                                           0.0, z=0.1),
                                           billboard=True, font_size=14.0,
                                           scale_invariant=True, color=blue, text=str(i))
                          for i, s in items]),
            entity("trails", lines=[
                line(list(r.trail), fx.LinePrimitiveLineType.LineStrip,
                     fx.Color(r=0.12, g=0.53, b=0.9, a=0.4), 0.03)
                for _, r in sorted(self._robots.items()) if r.trail and len(r.trail) >= 2]),
        ]
        if curve is not None and mine is not None:
            entities.append(entity("target_curve", lines=[
                line(curve, fx.LinePrimitiveLineType.LineStrip, green, 0.05)]))
            entities.append(entity("slots", spheres=[
                fx.SpherePrimitive(pose=self._pose(float(x), float(y), 0.0),
                                   size=fx.Vector3(x=0.25, y=0.25, z=0.05),
                                   color=fx.Color(r=0.18, g=0.49, b=0.2, a=0.6))
                for x, y in mine]))
        return fx.SceneUpdate(entities=entities)
