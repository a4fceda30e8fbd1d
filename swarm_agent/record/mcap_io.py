"""Team traffic in MCAP: the raw bus messages plus the Foxglove channels derived from them.

Every valid bus message is kept as it travelled, on a channel named by its key
(``swarm/{team}/robot/3/state``...) with message encoding ``msgpack`` and a JSON Schema
that declares the fields of its map (``swarm.bus.state``...); ``swarm replay`` publishes
those back. Next to them, :class:`McapTeamWriter` writes the channels of
:class:`~swarm_agent.record.foxglove.TeamChannels` (the table there): Foxglove's own
protobuf schemas for the 3D scene and poses, and JSON Schemas with declared fields for
the plots. Every channel has a schema.

Log times are the receive time (``swarm record``) or the run's start plus team time
(``swarm export``), in ns.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from swarm_agent.extras import require

require("mcap", "record")  # one clear line where the [record] extra is missing
from mcap.exceptions import McapError  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.writer import Writer  # noqa: E402

from swarm_agent.bus import keys, schema  # noqa: E402

from .foxglove import Record, TeamChannels  # noqa: E402

__all__ = ["RAW_ENCODING", "McapTeamWriter", "decode_key", "dropped_of_recording", "iter_raw",
           "team_of_recording"]

#: Message encoding of the raw bus channels.
RAW_ENCODING = "msgpack"
_DECODERS: dict[str, Any] = {"state": schema.decode_state, "sensed": schema.decode_sensed,
             "cmd": schema.decode_cmd, "diag": schema.decode_health}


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
        if msg.id != parts[1]:  # identity comes from the key, never the body
            raise schema.SchemaError(f"body names robot {msg.id} on the key {key}")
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
        self._derive = TeamChannels(raw=True)
        self.counts: dict[str, int] = {}
        self.drops = 0
        #: Messages left out per key, and the reason of the last one.
        self.dropped: dict[str, tuple[int, str]] = {}
        self._team_keys = {keys.shape_key(team), keys.tick_key(team), keys.stop_key(team)}

    def _channel(self, rec: Record) -> int:
        cid = self._channels.get(rec.topic)
        if cid is None:
            sid = self._schemas.get(rec.schema.name)
            if sid is None:
                sid = self._schemas[rec.schema.name] = self._w.register_schema(
                    name=rec.schema.name, encoding=rec.schema.encoding, data=rec.schema.data)
            cid = self._channels[rec.topic] = self._w.register_channel(
                topic=rec.topic, message_encoding=rec.message_encoding, schema_id=sid)
        return cid

    def write(self, key: str, payload: bytes, t_ns: int) -> bool:
        """Record one bus message (raw and derived); False if it was invalid (dropped)."""
        try:
            channel, rid, msg = decode_key(self.team, key, payload)
        except schema.SchemaError as exc:
            recorded = keys.parse_robot_key(key) is not None or key in self._team_keys
            why = str(exc) if recorded else "not a channel that recordings keep"
            self.drops += 1
            n, _ = self.dropped.get(key, (0, ""))
            self.dropped[key] = (n + 1, why)
            return False
        for rec in self._derive.records(key, channel, rid, msg, payload, t_ns):
            n = self.counts.get(rec.topic, 0)
            self._w.add_message(self._channel(rec), log_time=t_ns, data=rec.data,
                                publish_time=t_ns, sequence=n)
            self.counts[rec.topic] = n + 1
        return True

    def finish(self, **metadata: str) -> None:
        """Write the file's metadata (team, counts, drops) and its summary section."""
        self._w.add_metadata("swarm", {
            "team": self.team, "drops": str(self.drops), "counts": json.dumps(self.counts),
            "dropped": json.dumps({k: {"count": n, "last_reason": why}
                                   for k, (n, why) in sorted(self.dropped.items())}),
            **metadata})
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
    except (McapError, EOFError, struct.error) as exc:  # struct: a file too short
        raise ValueError(f"{path} is not a readable MCAP file: {exc}") from None
    raise ValueError(f"{path} has no 'swarm' metadata: not a swarm recording")


def dropped_of_recording(path: Path) -> dict[str, tuple[int, str]]:
    """Messages a recording left out, per key: ``(count, reason of the last one)``.

    Raises
    ------
    ValueError
        If the file is not a readable MCAP file.
    """
    try:
        with open(path, "rb") as fh:
            for meta in make_reader(fh).iter_metadata():
                if meta.name == "swarm" and "dropped" in meta.metadata:
                    d = json.loads(meta.metadata["dropped"])
                    return {k: (int(v["count"]), str(v["last_reason"])) for k, v in d.items()}
    except (McapError, EOFError, struct.error, json.JSONDecodeError, KeyError,
            TypeError) as exc:
        raise ValueError(f"{path} is not a readable MCAP file: {exc}") from None
    return {}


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
    except (McapError, EOFError, struct.error) as exc:  # struct: a file too short
        raise ValueError(f"{path} is not a readable MCAP file: {exc}") from None
