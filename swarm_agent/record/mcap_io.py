"""Team traffic in MCAP: the raw bus messages plus Foxglove channels derived from them.

Every valid bus message is kept as it travelled, on a channel named by its key
(``swarm/{team}/robot/3/state``...) with message encoding ``msgpack`` and no schema;
``swarm replay`` publishes those back. Next to them, :class:`McapTeamWriter` writes
channels Foxglove understands (JSON encoding, JSON Schema):

=========================  ======================  ======================================
topic                      schema                  content
=========================  ======================  ======================================
``/robot/{i}/pose``        foxglove.PoseInFrame    robot i's true pose, every state
``/robot/{i}/slot``        foxglove.PoseInFrame    its slot pose, every command
``/robot/{i}/diag``        plain JSON              pose, slot, slot error, wheels, task
                                                   errors, gains, task and guard flags
``/robot/{i}/health``      plain JSON              the agent's health report
``/team/poses``            foxglove.PosesInFrame   every robot's pose, every tick
``/team/scene``            foxglove.SceneUpdate    robots (arrows), slots, target curve
``/team/metrics``          plain JSON              mean and max slot error, min separation
``/team/shape``            plain JSON              the shape schedule and its ``seq``
``/team/stop``             plain JSON              the emergency stop
=========================  ======================  ======================================

Log times are the receive time (``swarm record``) or the run's start plus team time
(``swarm export``), in ns.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from swarm_agent.extras import require

require("mcap", "record")  # one clear line where the [record] extra is missing
from mcap.exceptions import McapError  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from swarm_agent.bus import keys, schema  # noqa: E402
from swarm_agent.core import pairwise_distances, shape_state, slots  # noqa: E402

from . import foxglove as fx  # noqa: E402

__all__ = ["RAW_ENCODING", "McapTeamWriter", "decode_key", "iter_raw", "team_of_recording"]

#: Message encoding of the raw bus channels.
RAW_ENCODING = "msgpack"
_CURVE_POINTS = 120
_SCALE_FLOOR = 0.05  # ControllerParams.scale_floor's default
_DECODERS: dict[str, Any] = {"state": schema.decode_state, "sensed": schema.decode_sensed,
             "cmd": schema.decode_cmd, "diag": schema.decode_health}


def _fin(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def decode_key(team: str, key: str, payload: bytes) -> tuple[str, int | None, Any]:
    """Decode a bus message by its key: ``(channel, robot id or None, message)``.

    Raises
    ------
    SchemaError
        If the payload is invalid, or the key is not one of the team's.
    """
    parts = keys.parse_robot_key(key)
    if parts is not None and parts[0] == team:
        msg = _DECODERS[parts[2]](payload)
        if msg.id != parts[1]:  # identity is the key's, on every channel (health too)
            raise schema.SchemaError(f"id {msg.id} does not match the key {key}")
        return parts[2], parts[1], msg
    for name, make, dec in (("shape", keys.shape_key, schema.decode_shape),
                            ("tick", keys.tick_key, schema.decode_tick),
                            ("stop", keys.stop_key, schema.decode_stop)):
        if key == make(team):
            return name, None, dec(payload)
    raise schema.SchemaError(f"{key} is not a recorded key of team {team}")


class McapTeamWriter:
    """Write one team's traffic to an MCAP file.

    Parameters
    ----------
    out : file object
        Opened for binary writing.
    team : str
        Team namespace (stored in the file's metadata, and the raw topics carry it).
    """

    def __init__(self, out: IO[bytes], team: str) -> None:
        self.team = keys.validate_team(team)
        self._w = Writer(out)
        self._w.start(profile="", library="nsb-swarm")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._states: dict[int, schema.StateMsg] = {}
        self._shape: schema.ShapeMsg | None = None
        self.counts: dict[str, int] = {}
        self.drops = 0

    # ------------------------------------------------------------------ channels

    def _schema(self, name: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            body = fx.SCHEMAS.get(name, {"type": "object"})
            sid = self._schemas[name] = self._w.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(body).encode())
        return sid

    def _channel(self, topic: str, schema_name: str | None) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            if schema_name is None:
                cid = self._w.register_channel(topic=topic, message_encoding=RAW_ENCODING,
                                               schema_id=0)
            else:
                cid = self._w.register_channel(topic=topic, message_encoding="json",
                                               schema_id=self._schema(schema_name))
            self._channels[topic] = cid
        return cid

    def _put(self, topic: str, schema_name: str | None, data: bytes, t_ns: int) -> None:
        self._w.add_message(self._channel(topic, schema_name), log_time=t_ns, data=data,
                            publish_time=t_ns, sequence=self.counts.get(topic, 0))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def _json(self, topic: str, schema_name: str, body: dict[str, Any], t_ns: int) -> None:
        self._put(topic, schema_name, json.dumps(body, allow_nan=False).encode(), t_ns)

    # ------------------------------------------------------------------ messages

    def write(self, key: str, payload: bytes, t_ns: int) -> bool:
        """Record one bus message (raw and derived); False if it was invalid (dropped)."""
        try:
            channel, rid, msg = decode_key(self.team, key, payload)
        except schema.SchemaError:
            self.drops += 1
            return False
        self._put(key, None, bytes(payload), t_ns)
        if channel == "state":
            self._states[msg.id] = msg
            self._json(f"/robot/{msg.id}/pose", "foxglove.PoseInFrame",
                       fx.pose_in_frame(t_ns, *msg.q), t_ns)
        elif channel == "cmd":
            self._cmd(msg, t_ns)
        elif channel == "diag":
            self._json(f"/robot/{rid}/health", "swarm.Health", {
                "role": msg.role, "mode": msg.mode, "drops": msg.drops,
                "counters": msg.counters,
                "timing": {k: _fin(v) for k, v in msg.timing.items()}}, t_ns)
        elif channel == "shape":
            self._shape = msg
            self._json("/team/shape", "swarm.Shape",
                       {"seq": msg.seq, "schedule": msg.schedule.to_dict()}, t_ns)
        elif channel == "tick":
            self._tick(msg, t_ns)
        elif channel == "stop":
            self._json("/team/stop", "swarm.Stop", {
                "engaged": msg.engaged, "source": msg.source, "reason": msg.reason}, t_ns)
        return True

    def _cmd(self, c: schema.CmdMsg, t_ns: int) -> None:
        st = self._states.get(c.id)
        body: dict[str, Any] = {"k": c.k, "t": c.t, "v_l": c.wheels[0], "v_r": c.wheels[1],
                                "drops": c.drops}
        if st is not None:
            body.update(x=st.q[0], y=st.q[1], theta=st.q[2])
        g = c.diag
        if g is not None:
            body.update(
                x_d=_fin(g.q_d[0]), y_d=_fin(g.q_d[1]), theta_d=_fin(g.q_d[2]),
                sigma2_err=[_fin(v) for v in g.sigma2_err],
                sigma3_err=[_fin(v) for v in g.sigma3_err],
                lam2=[_fin(v) for v in g.lam2], lam3=[_fin(v) for v in g.lam3],
                contrib=[_fin(v) for v in g.contrib], task1_active=int(g.task1_active),
                saturated=int(g.saturated), invalid=int(g.invalid),
                raw_peak=_fin(g.raw_peak))
            if st is not None and all(map(math.isfinite, g.q_d[:2])):
                body["slot_error"] = math.hypot(st.q[0] - g.q_d[0], st.q[1] - g.q_d[1])
            if all(map(math.isfinite, g.q_d)):
                self._json(f"/robot/{c.id}/slot", "foxglove.PoseInFrame",
                           fx.pose_in_frame(t_ns, *g.q_d), t_ns)
        self._json(f"/robot/{c.id}/diag", "swarm.RobotDiag", body, t_ns)

    def _tick(self, tick: schema.TickMsg, t_ns: int) -> None:
        states = [s for _, s in sorted(self._states.items())]
        if not states:
            return
        self._json("/team/poses", "foxglove.PosesInFrame",
                   fx.poses_in_frame(t_ns, [s.q for s in states]), t_ns)
        entities = [fx.scene_entity(t_ns, "robots", arrows=[
            fx.arrow(*s.q, length=0.5, color=(0.12, 0.53, 0.9)) for s in states])]
        metrics: dict[str, Any] = {"k": tick.k, "t": tick.t, "robots": len(states)}
        pos = np.array([s.q[:2] for s in states])
        if len(states) >= 2:
            metrics["min_separation"] = float(pairwise_distances(pos).min())
        if self._shape is not None:
            st = shape_state(self._shape.schedule, tick.t)
            curve = slots(st, np.linspace(0.0, 2 * np.pi, _CURVE_POINTS + 1),
                          scale_floor=_SCALE_FLOOR).pos
            mine = slots(st, np.array([s.phi for s in states]), scale_floor=_SCALE_FLOOR).pos
            err = np.hypot(*(pos - mine).T)
            metrics.update(mean_slot_error=float(err.mean()), max_slot_error=float(err.max()))
            entities.append(fx.scene_entity(t_ns, "target_curve", lines=[
                fx.line_strip([(float(x), float(y)) for x, y in curve], thickness=0.05,
                              color=(0.26, 0.63, 0.28))]))
            entities.append(fx.scene_entity(t_ns, "slots", spheres=[
                fx.sphere(float(x), float(y), diameter=0.25, color=(0.18, 0.49, 0.2, 0.6))
                for x, y in mine]))
        self._json("/team/scene", "foxglove.SceneUpdate",
                   {"deletions": [], "entities": entities}, t_ns)
        self._json("/team/metrics", "swarm.TeamMetrics", metrics, t_ns)

    def finish(self, **metadata: str) -> None:
        """Write the file's metadata (team, counts, drops) and its summary section."""
        self._w.add_metadata("swarm", {"team": self.team, "drops": str(self.drops),
                                       "counts": json.dumps(self.counts), **metadata})
        self._w.finish()


def team_of_recording(path: Path) -> str:
    """Team namespace a recording was made under (its ``swarm`` metadata).

    Raises
    ------
    ValueError
        If the file is not a recording of this project.
    """
    try:
        with open(path, "rb") as fh:
            for meta in make_reader(fh).iter_metadata():
                if meta.name == "swarm" and "team" in meta.metadata:
                    return keys.validate_team(meta.metadata["team"])
    except (McapError, EOFError) as exc:
        raise ValueError(f"{path} is not a readable MCAP file: {exc}") from None
    raise ValueError(f"{path} has no 'swarm' metadata: not a swarm recording")


def iter_raw(path: Path) -> Iterator[tuple[str, bytes, int]]:
    """Yield ``(key, payload, log_time_ns)`` of every raw bus message, in log-time order.

    Raises
    ------
    ValueError
        If the file is not a readable MCAP file.
    """
    try:
        with open(path, "rb") as fh:
            for _, channel, message in make_reader(fh).iter_messages(log_time_order=True):
                if channel.message_encoding == RAW_ENCODING:
                    yield channel.topic, message.data, message.log_time
    except (McapError, EOFError) as exc:
        raise ValueError(f"{path} is not a readable MCAP file: {exc}") from None
