"""The ``ros2`` backend: a real ROS 2 robot reached over Zenoh, no ROS install needed here.

Each robot of the group has a namespace (default ``/robot{i}``). The backend publishes
``geometry_msgs/msg/Twist`` on ``<ns>/cmd_vel`` and subscribes to ``nav_msgs/msg/Odometry``
on ``<ns>/odom`` (or ``geometry_msgs/msg/PoseStamped`` from a motion-capture system with
``pose=pose``), in the rmw_zenoh wire format (:mod:`world_sim.ros2.wire`) or the
zenoh-bridge-ros2dds form (``format=bridge``).

Wheel speeds convert to Twist with eq. (1) of the paper (``v = (v_L + v_R) / 2``,
``omega = (v_L - v_R) / (2 l)``), whose omega is the counter-clockwise yaw rate that
``angular.z`` carries in ROS (REP 103); the robot's driver maps Twist to its own wheels.

Safety: a command is finite and within the saturation or it becomes a stop; a deadman thread
publishes a zero Twist whenever no command came for ``deadman_s``; :meth:`Ros2Backend.stop`
publishes a zero Twist at once and keeps the robot stopped.

Options (``--backend 0-1=ros2:namespace=/tb{i},format=bridge``): ``namespace`` (``{i}`` is
the robot id), ``domain`` (ROS_DOMAIN_ID, 0), ``format`` (``rmw_zenoh`` or ``bridge``),
``cmd_topic`` (``cmd_vel``), ``pose_topic`` (``odom``), ``pose`` (``odometry`` or ``pose``),
``frame`` (``odom``: the odometry frame starts at the robot's start pose; ``world``: poses
are already in the team's frame), ``deadman_s``, ``max_speed`` (a lower wheel limit, m/s,
for first runs).
"""

from __future__ import annotations

import hashlib
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from swarm_agent.bus import DropCounter
from swarm_agent.core import RobotParams, twist_to_wheels, wheels_to_twist, wrap_angle

from ..backends.base import Array, Backend
from . import graph, wire

__all__ = ["NODE_NAME", "Ros2Backend", "graph_tokens", "ros2_factory"]

_log = logging.getLogger("world_sim.ros2")
_OPTIONS = ("namespace", "domain", "format", "cmd_topic", "pose_topic", "pose", "frame",
            "deadman_s", "max_speed")


def _compose(base: Array, rel: Array) -> Array:
    """Pose composition ``base (+) rel`` for (3,) poses."""
    c, s = math.cos(base[2]), math.sin(base[2])
    return np.array([base[0] + c * rel[0] - s * rel[1], base[1] + s * rel[0] + c * rel[1],
                     float(wrap_angle(base[2] + rel[2]))])


def _relative(a: Array, b: Array) -> Array:
    """``a^-1 (+) b``: pose ``b`` seen from pose ``a``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2]))])


class _Robot:
    """One ROS 2 robot: its publisher, subscriber and latest reading."""

    def __init__(self, rid: int, session: zenoh.Session, opts: dict[str, str],
                 drops: DropCounter) -> None:
        ns = "/" + opts.get("namespace", "/robot{i}").format(i=rid).strip("/")
        self.fmt = opts.get("format", "rmw_zenoh")
        domain = int(opts.get("domain", "0"))
        self.pose_kind = opts.get("pose", "odometry")
        if self.pose_kind not in ("odometry", "pose"):
            raise ValueError(f"ros2 option pose must be odometry or pose, got {self.pose_kind!r}")
        ptype = "nav_msgs/msg/Odometry" if self.pose_kind == "odometry" else \
            "geometry_msgs/msg/PoseStamped"
        cmd_topic = f"{ns}/{opts.get('cmd_topic', 'cmd_vel').strip('/')}"
        pose_topic = f"{ns}/{opts.get('pose_topic', 'odom').strip('/')}"
        self.domain, self.cmd_topic, self.pose_topic, self.pose_type = (
            domain, cmd_topic, pose_topic, ptype)
        self.cmd_key = wire.topic_key(cmd_topic, "geometry_msgs/msg/Twist", domain=domain,
                                      fmt=self.fmt)
        self.pose_key = wire.topic_key(pose_topic, ptype, domain=domain, fmt=self.fmt)
        # rmw_zenoh derives a GID by hashing the publisher's liveliness key; ours hashes the
        # data key (16 bytes, stable across restarts of the world-sim).
        self.gid = hashlib.sha256(f"nsb-swarm/{self.cmd_key}".encode()).digest()[:16]
        self.seq = 0
        self.drops = drops
        self.lock = threading.Lock()
        self.reading: tuple[Array, Array] | None = None  # (pose in its frame, wheels)
        self.received = 0
        self.pub = session.declare_publisher(self.cmd_key)
        self.sub = session.declare_subscriber(self.pose_key, self._on_pose)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        try:
            data = sample.payload.to_bytes()
            if self.fmt == "rmw_zenoh":
                att = sample.attachment
                if att is None:
                    raise wire.WireError("rmw_zenoh sample without its attachment")
                wire.decode_attachment(att.to_bytes())
            if self.pose_kind == "odometry":
                o = wire.decode_odometry(data)
                pos, quat, lin, ang = o.position, o.orientation, o.linear, o.angular
            else:
                pos, quat = wire.decode_pose_stamped(data)
                lin, ang = (math.nan, 0.0, 0.0), (0.0, 0.0, math.nan)
            yaw = wire.yaw_from_quaternion(*quat)
        except wire.WireError as exc:
            self.drops.reject("ros2-pose", exc)
            return
        pose = np.array([pos[0], pos[1], float(wrap_angle(yaw))])
        with self.lock:
            self.reading = (pose, np.array([lin[0], ang[2]]))
            self.received += 1

    def send(self, v: float, omega: float) -> None:
        payload = wire.encode_twist(v, omega)
        if self.fmt == "rmw_zenoh":
            self.seq += 1
            att = wire.encode_attachment(wire.Attachment(self.seq, time.time_ns(), self.gid))
            self.pub.put(payload, attachment=att)
        else:
            self.pub.put(payload)

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()


class Ros2Backend(Backend):
    """A group of ROS 2 robots (see the module docstring)."""

    kind = "ros2"
    lockstep = False

    def __init__(self, ids: tuple[int, ...], *, wheel_max_speed: float, half_axle: float,
                 session: zenoh.Session, options: dict[str, str] | None = None,
                 deadman_s: float = 0.5) -> None:
        opts = dict(options or {})
        unknown = sorted(set(opts) - set(_OPTIONS))
        if unknown:
            raise ValueError(f"unknown ros2 option(s) {unknown}; allowed: {', '.join(_OPTIONS)}")
        limit = float(opts.get("max_speed", wheel_max_speed))
        if not (math.isfinite(limit) and 0.0 < limit <= wheel_max_speed):
            raise ValueError(f"ros2 option max_speed must be in (0, {wheel_max_speed}], got {limit}")
        super().__init__(ids, wheel_max_speed=limit, half_axle=half_axle)
        self.deadman_s = float(opts.get("deadman_s", deadman_s))
        if not (math.isfinite(self.deadman_s) and 0.01 <= self.deadman_s <= 60.0):
            raise ValueError(f"ros2 option deadman_s must be in [0.01, 60], got {self.deadman_s}")
        self.frame = opts.get("frame", "odom")
        if self.frame not in ("odom", "world"):
            raise ValueError(f"ros2 option frame must be odom or world, got {self.frame!r}")
        self.drops = DropCounter(_log)
        self._robots = [_Robot(i, session, opts, self.drops) for i in self.ids]
        self._tokens = [session.liveliness().declare_token(k)
                        for k in graph_tokens(str(session.info.zid()), self._robots)]
        self._start = np.zeros((self.size, 3))
        self._origin: list[Array | None] = [None] * self.size
        self._cmd = np.zeros((self.size, 2))
        self._last_cmd = time.monotonic()
        self._lock = threading.Lock()
        self.deadman_stops = 0
        self.commands_sent = 0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._deadman, name="ros2-deadman", daemon=True)
        self._thread.start()

    @property
    def keys(self) -> list[tuple[str, str]]:
        """(command key, pose key) of each robot."""
        return [(r.cmd_key, r.pose_key) for r in self._robots]

    def ready(self) -> bool:
        """True once every robot has reported a pose."""
        return all(r.received > 0 for r in self._robots)

    def wait_ready(self, timeout: float, stop: threading.Event | None = None) -> None:
        """Wait (bounded) for every robot's first pose.

        Raises
        ------
        TimeoutError
            Naming the robots and the keys that stayed silent.
        """
        deadline = time.monotonic() + timeout
        while not self.ready():
            if stop is not None and stop.is_set():
                return
            if time.monotonic() > deadline:
                silent = [f"robot {i} ({r.pose_key})" for i, r in zip(self.ids, self._robots,
                                                                        strict=True)
                          if r.received == 0]
                raise TimeoutError(f"ros2 backend: no pose after {timeout} s from {', '.join(silent)}")
            time.sleep(0.02)

    def reset(self, q0: Array) -> None:
        """Record the robots' start poses in the team's frame.

        With ``frame=odom`` the robot is taken to stand at ``q0`` now: its latest odometry
        reading (or the first one to come) becomes the anchor of its odometry frame.
        """
        self._start = np.array(q0, dtype=float).reshape(self.size, 3)
        self._origin = []
        for r in self._robots:
            with r.lock:
                self._origin.append(None if r.reading is None else r.reading[0].copy())

    def _send(self, wheels: Array) -> None:
        v, omega = wheels_to_twist(wheels[:, 0], wheels[:, 1], half_axle=self.half_axle)
        for r, vi, wi in zip(self._robots, v, omega, strict=True):
            r.send(float(vi), float(wi))

    def apply(self, wheels: Array, *, dt: float) -> None:
        """Publish the robots' Twist now (real time: ``dt`` is not simulated)."""
        w = self._safe(wheels)
        with self._lock:
            self._cmd = w
            self._last_cmd = time.monotonic()
            self._send(w)
            self.commands_sent += 1

    def _deadman(self) -> None:
        period = min(self.deadman_s, 0.1)
        while not self._halt.wait(period):
            with self._lock:
                if self.stopped or time.monotonic() - self._last_cmd > self.deadman_s:
                    self._send(np.zeros((self.size, 2)))
                    self.deadman_stops += 1

    def pose(self) -> Array:
        """Latest reported poses in the team's frame (the start pose until the first one)."""
        out = self._start.copy()
        for j, r in enumerate(self._robots):
            with r.lock:
                reading = r.reading
            if reading is None:
                continue
            p = reading[0]
            if self.frame == "world":
                out[j] = p
                continue
            if self._origin[j] is None:
                self._origin[j] = p.copy()
            origin = self._origin[j]
            assert origin is not None
            out[j] = _compose(self._start[j], _relative(origin, p))
        return out

    def wheels(self) -> Array:
        """Wheel speeds from the reported twist, or the last command where none is given."""
        out = self._cmd.copy()
        for j, r in enumerate(self._robots):
            with r.lock:
                reading = r.reading
            if reading is not None and np.all(np.isfinite(reading[1])):
                left, right = twist_to_wheels(reading[1][0], reading[1][1], half_axle=self.half_axle)
                out[j] = np.clip([float(left), float(right)], -self.wheel_max_speed,
                                 self.wheel_max_speed)
        return out

    def health(self) -> dict[str, Any]:
        """Health with message counts, deadman stops and rejected messages."""
        out = super().health()
        out.update(poses_received=[r.received for r in self._robots],
                   commands_sent=self.commands_sent, deadman_stops=self.deadman_stops,
                   rejected_messages=dict(self.drops.counts),
                   keys=[{"cmd": c, "pose": p} for c, p in self.keys])
        return out

    def stop(self) -> None:
        """Publish a zero Twist now; the deadman keeps sending zeros."""
        with self._lock:
            super().stop()
            self._cmd = np.zeros((self.size, 2))
            self._send(self._cmd)

    def close(self) -> None:
        """Stop the robots, end the deadman thread, undeclare the Zenoh entities."""
        if not self.stopped:
            self.stop()
        self._halt.set()
        self._thread.join(timeout=2.0)
        for r in self._robots:
            r.close()
        for t in self._tokens:
            t.undeclare()
        self._tokens = []


#: Node name under which ``ros2 node list`` shows the world-sim's ROS 2 side.
NODE_NAME = "nsb_world_sim"


def graph_tokens(zid: str, robots: list[_Robot]) -> list[str]:
    """rmw_zenoh liveliness keys of our node, cmd_vel publishers and pose subscriptions.

    Only robots in the ``rmw_zenoh`` format get them (zenoh-bridge-ros2dds makes its own
    DDS discovery). One node per ROS domain; entity ids count from 1 within it.
    """
    out: list[str] = []
    nodes: dict[int, int] = {}  # domain -> next entity id
    for r in robots:
        if r.fmt != "rmw_zenoh":
            continue
        if r.domain not in nodes:
            out.append(graph.node_token(domain=r.domain, zid=zid, nid=0, node=NODE_NAME))
            nodes[r.domain] = 1
        eid = nodes[r.domain]
        out.append(graph.endpoint_token("MP", domain=r.domain, zid=zid, nid=0, eid=eid,
                                        node=NODE_NAME, topic=r.cmd_topic,
                                        type_name="geometry_msgs/msg/Twist"))
        out.append(graph.endpoint_token("MS", domain=r.domain, zid=zid, nid=0, eid=eid + 1,
                                        node=NODE_NAME, topic=r.pose_topic,
                                        type_name=r.pose_type))
        nodes[r.domain] = eid + 2
    return out


def ros2_factory(session: zenoh.Session, *, cmd_timeout_s: float = 0.5
                 ) -> Callable[[tuple[int, ...], dict[str, str], RobotParams], Backend]:
    """Return a factory of :class:`Ros2Backend` groups on ``session`` (for BackendTeam)."""

    def make(ids: tuple[int, ...], opts: dict[str, str], robot: RobotParams) -> Backend:
        return Ros2Backend(ids, wheel_max_speed=robot.wheel_max_speed, half_axle=robot.half_axle,
                           session=session, options=opts, deadman_s=cmd_timeout_s)

    return make
