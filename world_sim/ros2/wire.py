"""ROS 2 on Zenoh without ROS: key expressions, the rmw_zenoh attachment and CDR messages.

Pure Python (``struct``); no zenoh import. Sources (docs/hardware.md cites them in full):

* **Key expression** of a topic in rmw_zenoh (``rmw_zenoh_cpp``, ``liveliness_utils.cpp``;
  the same format in rmw_zenohpico's ``ros_topic_name_to_zenoh_key``):
  ``<domain_id>/<topic name without its leading and trailing '/'>/<DDS type name>/<type hash>``,
  e.g. ``0/robot0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...``.
* **Attachment** (rmw_zenoh >= 0.6.0, ``attachment_helpers.cpp``, serialized with
  ``zenoh::ext::Serializer``): int64 sequence number (little endian), int64 source
  timestamp (ns since the UNIX epoch), the GID as a sequence: one LEB128 length byte (16)
  and 16 bytes; 33 bytes in all.
* **Payload**: CDR (XCDR1, little endian) after the 4-byte encapsulation header
  ``00 01 00 00``; alignment counts from the end of the header.
* **Type hashes** (REP 2016, RIHS01 = SHA-256 of the canonical type description), checked
  against the ``rosbags`` implementation in tests/test_ros2_wire.py.
* **zenoh-bridge-ros2dds** form: the key is the topic name without its leading '/', no
  attachment, the same CDR payload.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = [
    "CDR_HEADER",
    "FORMATS",
    "TYPES",
    "Attachment",
    "Odometry",
    "RosType",
    "WireError",
    "decode_attachment",
    "decode_odometry",
    "decode_pose_stamped",
    "decode_twist",
    "encode_attachment",
    "encode_odometry",
    "encode_twist",
    "topic_key",
    "yaw_from_quaternion",
]

#: XCDR1 little-endian encapsulation header (representation id CDR_LE, options 0).
CDR_HEADER = b"\x00\x01\x00\x00"
#: The two key/attachment conventions we speak.
FORMATS = ("rmw_zenoh", "bridge")
_GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + _GID_SIZE


class WireError(ValueError):
    """A message that cannot be decoded (counted and dropped by the caller)."""


@dataclass(frozen=True)
class RosType:
    """A ROS 2 message type as rmw_zenoh names it on the wire."""

    name: str
    dds_name: str
    rihs01: str


#: Types we use. Hashes: REP 2016 RIHS01 of ROS 2 Jazzy's definitions (tests recompute them).
TYPES = {
    "geometry_msgs/msg/Twist": RosType(
        "geometry_msgs/msg/Twist", "geometry_msgs::msg::dds_::Twist_",
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"),
    "nav_msgs/msg/Odometry": RosType(
        "nav_msgs/msg/Odometry", "nav_msgs::msg::dds_::Odometry_",
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"),
    "geometry_msgs/msg/PoseStamped": RosType(
        "geometry_msgs/msg/PoseStamped", "geometry_msgs::msg::dds_::PoseStamped_",
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"),
}


def topic_key(topic: str, type_name: str, *, domain: int = 0, fmt: str = "rmw_zenoh") -> str:
    """Zenoh key expression of a ROS 2 topic.

    Parameters
    ----------
    topic : str
        Fully qualified topic name, e.g. ``/robot0/cmd_vel``.
    type_name : str
        A key of :data:`TYPES`.
    domain : int
        ``ROS_DOMAIN_ID`` (rmw_zenoh form only).
    fmt : str
        ``"rmw_zenoh"`` or ``"bridge"`` (zenoh-bridge-ros2dds: the bare topic name).

    Raises
    ------
    ValueError
        On an empty or malformed topic, an unknown type or format, a bad domain.
    """
    name = topic.strip("/")
    if not name or "//" in name or any(c in name for c in "*$?#"):
        raise ValueError(f"bad ROS 2 topic name {topic!r}")
    if fmt == "bridge":
        return name
    if fmt != "rmw_zenoh":
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    if not (isinstance(domain, int) and 0 <= domain <= 232):
        raise ValueError(f"ROS domain id must be in [0, 232], got {domain!r}")
    t = TYPES.get(type_name)
    if t is None:
        raise ValueError(f"unknown type {type_name!r}; known: {', '.join(TYPES)}")
    return f"{domain}/{name}/{t.dds_name}/{t.rihs01}"


@dataclass(frozen=True)
class Attachment:
    """The rmw_zenoh attachment of one sample."""

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes


def encode_attachment(a: Attachment) -> bytes:
    """Serialize an attachment as rmw_zenoh does (33 bytes)."""
    if len(a.gid) != _GID_SIZE:
        raise ValueError(f"GID must be {_GID_SIZE} bytes, got {len(a.gid)}")
    return struct.pack("<qqB", a.sequence_number, a.source_timestamp_ns, _GID_SIZE) + a.gid


def decode_attachment(data: bytes) -> Attachment:
    """Parse a 33-byte rmw_zenoh attachment.

    Raises
    ------
    WireError
        If the size or the GID length byte is wrong.
    """
    if len(data) != ATTACHMENT_SIZE:
        raise WireError(f"attachment must be {ATTACHMENT_SIZE} bytes, got {len(data)}")
    seq, stamp, n = struct.unpack_from("<qqB", data)
    if n != _GID_SIZE:
        raise WireError(f"attachment GID length byte is {n}, expected {_GID_SIZE}")
    return Attachment(seq, stamp, bytes(data[17:]))


class _Writer:
    def __init__(self) -> None:
        self.buf = bytearray()

    def align(self, n: int) -> None:
        self.buf += b"\x00" * (-len(self.buf) % n)

    def f64(self, *xs: float) -> None:
        self.align(8)
        self.buf += struct.pack(f"<{len(xs)}d", *xs)

    def u32(self, x: int) -> None:
        self.align(4)
        self.buf += struct.pack("<I", x)

    def i32(self, x: int) -> None:
        self.align(4)
        self.buf += struct.pack("<i", x)

    def string(self, s: str) -> None:
        raw = s.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf += raw

    def done(self) -> bytes:
        return CDR_HEADER + bytes(self.buf)


class _Reader:
    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[:2] != CDR_HEADER[:2]:
            raise WireError("payload does not start with the CDR little-endian header 00 01")
        self.data, self.pos = memoryview(data)[4:], 0

    def _take(self, align: int, size: int) -> memoryview:
        self.pos += -self.pos % align
        if self.pos + size > len(self.data):
            raise WireError("CDR payload is truncated")
        out = self.data[self.pos:self.pos + size]
        self.pos += size
        return out

    def f64(self, n: int) -> tuple[float, ...]:
        return struct.unpack(f"<{n}d", self._take(8, 8 * n))

    def u32(self) -> int:
        return int(struct.unpack("<I", self._take(4, 4))[0])

    def i32(self) -> int:
        return int(struct.unpack("<i", self._take(4, 4))[0])

    def string(self) -> str:
        n = self.u32()
        if n == 0 or n > 4096:
            raise WireError(f"CDR string length {n} is out of range")
        raw = bytes(self._take(1, n))
        if raw[-1] != 0:
            raise WireError("CDR string is not NUL-terminated")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            raise WireError("CDR string is not UTF-8") from None


def _finite(values: tuple[float, ...], what: str) -> tuple[float, ...]:
    if not all(math.isfinite(v) for v in values):
        raise WireError(f"{what} holds a non-finite number")
    return values


def encode_twist(v: float, omega: float) -> bytes:
    """CDR of ``geometry_msgs/msg/Twist`` with ``linear.x = v`` and ``angular.z = omega``."""
    w = _Writer()
    w.f64(v, 0.0, 0.0, 0.0, 0.0, omega)
    return w.done()


def decode_twist(data: bytes) -> tuple[float, ...]:
    """Decode a Twist into ``(lx, ly, lz, ax, ay, az)``.

    Raises
    ------
    WireError
        On a bad header, a short payload or a non-finite number.
    """
    return _finite(_Reader(data).f64(6), "Twist")


@dataclass(frozen=True)
class Odometry:
    """The fields of ``nav_msgs/msg/Odometry`` that we use (plus the frames)."""

    stamp_sec: int
    stamp_nanosec: int
    frame_id: str
    child_frame_id: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    linear: tuple[float, float, float]
    angular: tuple[float, float, float]


def _header(w: _Writer, sec: int, nanosec: int, frame_id: str) -> None:
    w.i32(sec)
    w.u32(nanosec)
    w.string(frame_id)


def encode_odometry(o: Odometry) -> bytes:
    """CDR of ``nav_msgs/msg/Odometry`` (covariances zero)."""
    w = _Writer()
    _header(w, o.stamp_sec, o.stamp_nanosec, o.frame_id)
    w.string(o.child_frame_id)
    w.f64(*o.position, *o.orientation)
    w.f64(*([0.0] * 36))
    w.f64(*o.linear, *o.angular)
    w.f64(*([0.0] * 36))
    return w.done()


def decode_odometry(data: bytes) -> Odometry:
    """Decode ``nav_msgs/msg/Odometry``.

    Raises
    ------
    WireError
        On any malformed or non-finite content.
    """
    r = _Reader(data)
    sec, nsec, frame = r.i32(), r.u32(), r.string()
    child = r.string()
    pose = _finite(r.f64(7), "Odometry pose")
    r.f64(36)
    tw = _finite(r.f64(6), "Odometry twist")
    r.f64(36)
    return Odometry(sec, nsec, frame, child, (pose[0], pose[1], pose[2]),
                    (pose[3], pose[4], pose[5], pose[6]), (tw[0], tw[1], tw[2]),
                    (tw[3], tw[4], tw[5]))


def decode_pose_stamped(data: bytes) -> tuple[tuple[float, float, float],
                                              tuple[float, float, float, float]]:
    """Decode ``geometry_msgs/msg/PoseStamped`` (a motion-capture pose) to position, quaternion.

    Raises
    ------
    WireError
        On any malformed or non-finite content.
    """
    r = _Reader(data)
    r.i32(), r.u32(), r.string()
    p = _finite(r.f64(7), "PoseStamped")
    return (p[0], p[1], p[2]), (p[3], p[4], p[5], p[6])


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z, counter-clockwise) of a unit quaternion.

    Raises
    ------
    WireError
        If the quaternion is (near) zero.
    """
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm > 1e-9:
        raise WireError("orientation quaternion is zero")
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
