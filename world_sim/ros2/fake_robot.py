"""A fake ROS 2 robot for tests and demos: it speaks rmw_zenoh's wire format over Zenoh.

It decodes every ``geometry_msgs/msg/Twist`` on ``<ns>/cmd_vel`` with an independent CDR
implementation (the ``rosbags`` package, a test dependency), checks the rmw_zenoh attachment
with its own parser, integrates a unicycle at ``--rate`` Hz, and publishes
``nav_msgs/msg/Odometry`` on ``<ns>/odom`` (serialized by ``rosbags``), starting at the
origin of its odometry frame. Like a robot driver, it stops when commands stop for
``--cmd-timeout`` s. With ``--log FILE`` it appends one JSON line per received command
(the decoded Twist and attachment), so that a test can check what reached the robot.

Run: ``python -m world_sim.ros2.fake_robot --connect tcp/127.0.0.1:7447 --namespace /robot0``.
It prints ``ready`` on stdout once its subscriber and publisher are declared.
"""

from __future__ import annotations

import json
import math
import signal
import struct
import sys
import threading
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from swarm_agent.bus.session import client_config

app = typer.Typer(rich_markup_mode=None, add_completion=False, pretty_exceptions_enable=False)

_TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
_ODOM_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"


def _keys(ns: str, domain: int, fmt: str) -> tuple[str, str]:
    base = ns.strip("/")
    if fmt == "bridge":
        return f"{base}/cmd_vel", f"{base}/odom"
    return (f"{domain}/{base}/cmd_vel/geometry_msgs::msg::dds_::Twist_/{_TWIST_HASH}",
            f"{domain}/{base}/odom/nav_msgs::msg::dds_::Odometry_/{_ODOM_HASH}")


def _parse_attachment(raw: bytes) -> dict[str, Any]:
    """Parse the rmw_zenoh attachment on its own (int64, int64, LEB128 16, 16 bytes)."""
    if len(raw) != 33 or raw[16] != 16:
        raise ValueError(f"attachment of {len(raw)} bytes is not rmw_zenoh's 33-byte layout")
    seq, stamp = struct.unpack_from("<qq", raw)
    return {"seq": seq, "stamp_ns": stamp, "gid": raw[17:].hex()}


@app.command()
def main(
    connect: Annotated[str, typer.Option(help="Zenoh router endpoint.")] = "tcp/127.0.0.1:7447",
    namespace: Annotated[str, typer.Option(help="Robot namespace.")] = "/robot0",
    domain: Annotated[int, typer.Option(help="ROS_DOMAIN_ID.")] = 0,
    fmt: Annotated[str, typer.Option("--format", help="rmw_zenoh or bridge.")] = "rmw_zenoh",
    rate: Annotated[float, typer.Option(help="Odometry rate, Hz.")] = 20.0,
    half_axle: Annotated[float, typer.Option(help="Half the wheel separation, m.")] = 0.1786,
    cmd_timeout: Annotated[float, typer.Option(help="Stop after this long without a command, s.")] = 0.5,
    log: Annotated[Path | None, typer.Option(help="Append received commands here (JSON lines).")] = None,
    connect_wait: Annotated[float, typer.Option(help="Keep trying to reach the router this long, s.")] = 30.0,
) -> None:
    """Run one fake ROS 2 robot until SIGTERM/SIGINT."""
    import zenoh
    from rosbags.typesys import Stores, get_typestore


    ts = get_typestore(Stores.ROS2_JAZZY)
    Odometry = ts.types["nav_msgs/msg/Odometry"]
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    PWC, Pose = ts.types["geometry_msgs/msg/PoseWithCovariance"], ts.types["geometry_msgs/msg/Pose"]
    Point, Quat = ts.types["geometry_msgs/msg/Point"], ts.types["geometry_msgs/msg/Quaternion"]
    TWC, Twist = ts.types["geometry_msgs/msg/TwistWithCovariance"], ts.types["geometry_msgs/msg/Twist"]
    Vec = ts.types["geometry_msgs/msg/Vector3"]
    import numpy as np

    cmd_key, odom_key = _keys(namespace, domain, fmt)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    lock = threading.Lock()
    state = {"v": 0.0, "w": 0.0, "last": -math.inf, "bad": 0, "count": 0}
    out = log.open("a", encoding="utf-8") if log is not None else None

    def on_cmd(sample: zenoh.Sample) -> None:
        rec: dict[str, Any] = {"t": time.time()}
        try:
            msg: Any = ts.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
            if fmt == "rmw_zenoh":
                att = sample.attachment
                if att is None:
                    raise ValueError("no attachment")
                rec["attachment"] = _parse_attachment(att.to_bytes())
            vals = [msg.linear.x, msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y,
                    msg.angular.z]
            if not all(math.isfinite(x) for x in vals):
                raise ValueError("non-finite Twist")
        except Exception as exc:  # any decode failure is counted and logged, never fatal
            with lock:
                state["bad"] += 1
            rec["error"] = f"{type(exc).__name__}: {exc}"
        else:
            rec["twist"] = vals
            with lock:
                state["v"], state["w"], state["last"] = vals[0], vals[5], time.monotonic()
                state["count"] += 1
        if out is not None:
            with lock:
                out.write(json.dumps(rec) + "\n")
                out.flush()

    session = None
    deadline = time.monotonic() + connect_wait
    while session is None:  # the team's router may come up after the robot (bounded wait)
        try:
            session = zenoh.open(client_config(connect))
        except zenoh.ZError:
            if time.monotonic() > deadline or stop.wait(0.2):
                print(f"fake_robot: no router at {connect} after {connect_wait} s", file=sys.stderr)
                raise typer.Exit(code=1) from None
    with session:
        sub = session.declare_subscriber(cmd_key, on_cmd)
        pub = session.declare_publisher(odom_key)
        gid = bytes(range(16))
        print("ready", flush=True)
        x = y = th = 0.0
        seq, period = 0, 1.0 / rate
        nxt = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            with lock:
                fresh = now - state["last"] <= cmd_timeout
                v, w = (state["v"], state["w"]) if fresh else (0.0, 0.0)
            half = 0.5 * w * period
            chord = v * period * float(np.sinc(half / np.pi))
            x += chord * math.cos(th + half)
            y += chord * math.sin(th + half)
            th = math.atan2(math.sin(th + w * period), math.cos(th + w * period))
            stamp = time.time_ns()
            msg = Odometry(
                header=Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="odom"),
                child_frame_id="base_link",
                pose=PWC(pose=Pose(position=Point(x=x, y=y, z=0.0),
                                   orientation=Quat(x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))),
                         covariance=np.zeros(36)),
                twist=TWC(twist=Twist(linear=Vec(x=v, y=0.0, z=0.0), angular=Vec(x=0.0, y=0.0, z=w)),
                          covariance=np.zeros(36)))
            payload = bytes(ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
            if fmt == "rmw_zenoh":
                seq += 1
                pub.put(payload, attachment=struct.pack("<qqB", seq, stamp, 16) + gid)
            else:
                pub.put(payload)
            nxt += period
            stop.wait(max(0.0, nxt - time.monotonic()))
        sub.undeclare()
        pub.undeclare()
    if out is not None:
        out.close()
    print(json.dumps({"commands": state["count"], "rejected": state["bad"]}), file=sys.stderr)


if __name__ == "__main__":
    app()
