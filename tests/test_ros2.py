"""ROS 2 robots over Zenoh: the wire format against rosbags, the deadman, a mixed team.

The wire tests check our CDR codec and type hashes against ``rosbags`` (an independent
implementation). The zenoh tests use a real router on loopback and real processes (the fake
ROS 2 robot decodes with ``rosbags``); every process is torn down in a ``finally``.
"""

import json
import math
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from swarm_agent.bus.session import open_client
from swarm_agent.core import RobotParams, twist_to_wheels, wheels_to_twist
from swarm_agent.procgroup import ProcessGroup
from world_sim.ros2 import Ros2Backend, wire

TS = get_typestore(Stores.ROS2_JAZZY)
ROBOT = RobotParams()
SWARM = str(Path(sys.executable).with_name("swarm"))


@pytest.mark.parametrize("name", sorted(wire.TYPES))
def test_type_hashes_match_rosbags_rihs01(name):
    assert wire.TYPES[name].rihs01 == TS.hash_rihs01(name)


def test_twist_and_odometry_cdr_match_rosbags_byte_for_byte():
    b = wire.encode_twist(0.7, -0.25)
    m = TS.deserialize_cdr(b, "geometry_msgs/msg/Twist")
    assert (m.linear.x, m.angular.z, m.linear.y, m.angular.x) == (0.7, -0.25, 0.0, 0.0)
    assert bytes(TS.serialize_cdr(m, "geometry_msgs/msg/Twist")) == b
    assert len(b) == 4 + 48
    assert b[:4] == b"\x00\x01\x00\x00"
    o = wire.Odometry(12, 345, "odom", "base_link", (1.5, -2.0, 0.0), (0.0, 0.0, 0.6, 0.8),
                      (0.3, 0.0, 0.0), (0.0, 0.0, -0.1))
    enc = wire.encode_odometry(o)
    m = TS.deserialize_cdr(enc, "nav_msgs/msg/Odometry")
    assert m.header.frame_id == "odom"
    assert m.child_frame_id == "base_link"
    assert (m.pose.pose.position.x, m.pose.pose.orientation.z) == (1.5, 0.6)
    assert bytes(TS.serialize_cdr(m, "nav_msgs/msg/Odometry")) == enc
    assert wire.decode_odometry(enc) == o


def test_bad_payloads_are_rejected_with_a_clear_error():
    good = wire.encode_twist(0.1, 0.2)
    for bad, what in ((good[:20], "truncated"), (b"\x01\x00" + good[2:], "header"),
                      (wire.encode_twist(math.nan, 0.0), "non-finite"), (b"", "header")):
        with pytest.raises(wire.WireError, match=what):
            wire.decode_twist(bad)
    with pytest.raises(wire.WireError, match="33"):
        wire.decode_attachment(b"\x00" * 32)
    with pytest.raises(wire.WireError, match="zero"):
        wire.yaw_from_quaternion(0.0, 0.0, 0.0, 0.0)


def test_keys_and_attachment_follow_rmw_zenoh():
    k = wire.topic_key("/robot0/cmd_vel", "geometry_msgs/msg/Twist", domain=3)
    assert k == ("3/robot0/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
                 "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")
    assert wire.topic_key("/robot0/odom/", "nav_msgs/msg/Odometry", fmt="bridge") == "robot0/odom"
    with pytest.raises(ValueError, match="topic"):
        wire.topic_key("/a/*/b", "geometry_msgs/msg/Twist")
    a = wire.Attachment(7, 1_700_000_000_123_456_789, bytes(range(16)))
    raw = wire.encode_attachment(a)
    assert len(raw) == 33
    assert raw[16] == 16
    assert struct.unpack_from("<qq", raw) == (7, 1_700_000_000_123_456_789)
    assert wire.decode_attachment(raw) == a


def test_twist_conversion_keeps_the_papers_sign_convention():
    # eq. (1): theta_dot = (v_L - v_R) / (2 l); left faster turns counter-clockwise here,
    # which is ROS's positive angular.z (REP 103).
    v, w = wheels_to_twist(np.array(0.6), np.array(0.4), half_axle=ROBOT.half_axle)
    assert float(v) == pytest.approx(0.5)
    assert float(w) == pytest.approx(0.2 / (2 * ROBOT.half_axle))
    left, right = twist_to_wheels(v, w, half_axle=ROBOT.half_axle)
    assert (float(left), float(right)) == pytest.approx((0.6, 0.4))
    assert wire.yaw_from_quaternion(0.0, 0.0, math.sin(0.4), math.cos(0.4)) == pytest.approx(0.8)


# --------------------------------------------------------------------------- over zenoh

@pytest.mark.zenoh
def test_deadman_and_stop_send_a_zero_twist(router):
    seen: list[tuple[float, float, float, int]] = []
    got = threading.Condition()

    def on_cmd(sample):
        m = TS.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
        seq = struct.unpack_from("<q", sample.attachment.to_bytes())[0]
        with got:
            seen.append((time.monotonic(), m.linear.x, m.angular.z, seq))
            got.notify_all()

    def wait_for(pred, timeout=10.0):
        with got:
            assert got.wait_for(lambda: pred(seen), timeout=timeout), seen[-5:]

    with open_client(router.endpoint) as session:
        key = wire.topic_key("/robot4/cmd_vel", "geometry_msgs/msg/Twist")
        sub = router.session.declare_subscriber(key, on_cmd)
        b = Ros2Backend((4,), wheel_max_speed=2.2, half_axle=ROBOT.half_axle, session=session,
                        options={"max_speed": "0.5"}, deadman_s=0.3)
        try:
            b.reset(np.zeros((1, 3)))
            b.apply(np.array([[2.0, 1.0]]), dt=0.05)  # beyond max_speed: clipped to 0.5
            wait_for(lambda s: any(x > 0 for _, x, _, _ in s))
            first = next(r for r in seen if r[1] > 0)
            assert first[1] == pytest.approx(0.5)
            assert first[2] == pytest.approx(0.0)
            sent = time.monotonic()
            wait_for(lambda s: s[-1][0] > sent and s[-1][1] == 0.0 and s[-1][2] == 0.0)
            zero_at = next(t for t, x, _, _ in seen if t > sent and x == 0.0)
            assert zero_at - sent >= 0.3 - 0.05  # the deadman waits deadman_s, no less
            assert b.deadman_stops >= 1
            b.apply(np.array([[np.nan, 0.1]]), dt=0.05)  # non-finite: a stop, counted
            assert b.rejected_commands == 1
            n = len(seen)
            b.stop()
            wait_for(lambda s: len(s) > n)
            assert all(x == 0.0 and w == 0.0 for _, x, w, _ in seen[n:])
            b.apply(np.array([[0.4, 0.4]]), dt=0.05)  # after stop(): still zero
            wait_for(lambda s: len(s) > n + 1)
            assert all(x == 0.0 for _, x, _, _ in seen[n:])
            seqs = [s for *_, s in seen]
            assert seqs == sorted(seqs)
            assert seqs[0] == 1
        finally:
            b.close()
            sub.undeclare()


def fake_robot(group, endpoint, name, namespace, log):
    return group.start(name, [sys.executable, "-m", "world_sim.ros2.fake_robot", "--connect",
                              endpoint, "--namespace", namespace, "--log", str(log)])


def check_commands(log, *, limit=2.2):
    """Every command the fake robot decoded (with rosbags) is finite and within the limit."""
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    assert recs
    assert not [r for r in recs if "error" in r]
    seqs = [r["attachment"]["seq"] for r in recs]
    assert seqs == sorted(seqs)
    for r in recs:
        v, w = r["twist"][0], r["twist"][5]
        left, right = twist_to_wheels(np.array(v), np.array(w), half_axle=ROBOT.half_axle)
        assert max(abs(float(left)), abs(float(right))) <= limit + 1e-9
    return recs


@pytest.mark.zenoh
def test_swarm_run_mixes_a_fake_ros2_robot_with_emulated_ones(tmp_path):
    """`swarm run E6 --backend 1=ros2`: robot 1 is a (fake) ROS 2 robot, 0 and 2 emulated."""
    from swarm_agent.bus.session import free_tcp_port
    from world_sim.rundir import read_run_dir

    port = free_tcp_port("127.0.0.1")
    group = ProcessGroup(tmp_path)
    try:
        log = tmp_path / "robot1.jsonl"
        fake_robot(group, f"tcp/127.0.0.1:{port}", "fake1", "/robot1", log)
        out = tmp_path / "run"
        run = group.start("swarm-run", [SWARM, "run", "E6", "--robots", "3", "--duration", "15",
                                        "--backend", "1=ros2", "--router-port", str(port),
                                        "--out", str(out), "--quiet", "--no-figures"])
        assert run.wait(timeout=300) == 0, group.tail("swarm-run")
        summary, logs = read_run_dir(out)
        d = summary["distributed"]
        assert d["mode"] == "realtime"  # auto: a ros2 robot moves in wall-clock time
        assert summary["hardware_robots"] == [0, 1, 2]
        kinds = {g["kind"]: g["robots"] for g in summary["backends"]["groups"]}
        assert kinds == {"pioneer": [0, 2], "ros2": [1]}
        ros = next(h for h in d["backend_health"] if h["kind"] == "ros2")
        assert ros["poses_received"][0] > 100
        assert not ros["rejected_messages"]
        # Robot 1 is scored on what it reported; it stays on its moving slot.
        g = logs[1]
        err = [math.hypot(g["x"][k] - g["x_d"][k], g["y"][k] - g["y_d"][k])
               for k in range(len(g["t"]))]
        assert max(err[len(err) // 2:]) < 0.05
        assert math.hypot(g["x"][-1] - g["x"][0], g["y"][-1] - g["y"][0]) > 0.02
        recs = check_commands(log)
        assert recs[-1]["twist"] == [0.0] * 6  # the run ended with a stop
        # Every Twist the robot decoded is one of robot 1's logged wheel commands, converted
        # with eq. (1): nothing lost in the chain agent -> world-sim -> rmw_zenoh -> rosbags.
        v_log, w_log = wheels_to_twist(np.asarray(g["vL"]), np.asarray(g["vR"]),
                                       half_axle=ROBOT.half_axle)
        moving = [r["twist"] for r in recs if any(r["twist"])]
        assert len(moving) > 100
        assert any(abs(t[5]) > 1e-3 for t in moving)  # it turns, so the sign of omega matters
        for t in moving:
            assert np.min(np.hypot(v_log - t[0], w_log - t[5])) < 1e-7
    finally:
        group.stop()


@pytest.mark.zenoh
@pytest.mark.slow
def test_21_robots_with_two_fake_ros2_robots_converge(router, tmp_path):
    """2 fake ROS 2 robots among 19 simulated ones (E2's ellipse), real time, 21 agents."""
    from faultkit import STARTUP_S, Team

    from swarm_agent.bus.session import LivelinessWatch
    from world_sim.rundir import read_run_dir

    group = ProcessGroup(tmp_path)
    team = None
    try:
        with LivelinessWatch(router.session, "swarm/**") as watch:
            logs_in = [tmp_path / f"robot{i}.jsonl" for i in (0, 1)]
            for i, log in enumerate(logs_in):
                fake_robot(group, router.endpoint, f"fake{i}", f"/robot{i}", log)
            team = Team(router.endpoint, tmp_path, team="mix21", scenario="E2", robots=21, mode="realtime")
            team.start(watch)
            out = tmp_path / "run"
            argv = [sys.executable, "-m", "world_sim.cli", "--scenario", "E2", "--robots", "21",
                    "--duration", "40", "--out", str(out), "--no-figures", "--backend",
                    "0-1=ros2", "--wait-s", str(STARTUP_S), *team.common]
            world = team.group.start("world", argv)
            assert world.wait(timeout=600) == 0, team.group.tail("world")
        summary, logs = read_run_dir(out)
        assert summary["hardware_robots"] == [0, 1]
        assert summary["collisions"] == 0
        # Converges: every robot ends near its moving slot (E2 starts on the slots and the
        # ellipse turns from horizontal to vertical); the real robots as well as the rest.
        assert summary["table1_hardware"]["abs_error_mm"] < 100.0
        assert summary["table1_simulated"]["abs_error_mm"] < 100.0
        for g in logs[:2]:
            assert math.hypot(g["x"][-1] - g["x"][0], g["y"][-1] - g["y"][0]) > 0.1
        for g, log in zip(logs[:2], logs_in, strict=True):
            recs = check_commands(log)
            assert recs[-1]["twist"] == [0.0] * 6
            assert len(recs) > 400  # 40 s of 20 Hz commands, most of them delivered
            v_log, w_log = wheels_to_twist(np.asarray(g["vL"]), np.asarray(g["vR"]),
                                           half_axle=ROBOT.half_axle)
            for r in recs:
                if any(r["twist"]):
                    t = r["twist"]
                    assert np.min(np.hypot(v_log - t[0], w_log - t[5])) < 1e-7
    finally:
        if team is not None:
            team.group.stop()
        group.stop()


def _odometry_bytes(x, y, yaw):
    T = TS.types
    msg = T["nav_msgs/msg/Odometry"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=2),
                                        frame_id="odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                              w=math.cos(yaw / 2))),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.2, y=0.0, z=0.0),
                                               angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)))
    return bytes(TS.serialize_cdr(msg, "nav_msgs/msg/Odometry"))


@pytest.mark.zenoh
def test_pose_sources_frames_and_formats(router):
    T = TS.types
    att = wire.encode_attachment(wire.Attachment(1, 0, bytes(16)))
    with open_client(router.endpoint) as session:
        odo = Ros2Backend((0,), wheel_max_speed=2.2, half_axle=ROBOT.half_axle, session=session)
        bridge = Ros2Backend((1,), wheel_max_speed=2.2, half_axle=ROBOT.half_axle, session=session,
                             options={"format": "bridge"})
        mocap = Ros2Backend((2,), wheel_max_speed=2.2, half_axle=ROBOT.half_axle, session=session,
                            options={"pose": "pose", "pose_topic": "mocap", "frame": "world"})
        try:
            start = np.array([[2.0, 1.0, math.pi / 2]])
            for b in (odo, bridge, mocap):
                b.reset(start)
            pub = router.session.declare_publisher(odo.keys[0][1])
            # The odometry readings are not re-sent (the drop count below is exact): they are
            # put once the backend's subscriber has reached the router (bounded wait).
            deadline = time.monotonic() + 10.0
            while not pub.matching_status.matching:
                assert time.monotonic() < deadline, "the odometry subscriber never reached the router"
                time.sleep(0.01)
            pub.put(_odometry_bytes(5.0, 5.0, 0.0))  # no attachment: rejected by rmw_zenoh form
            pub.put(_odometry_bytes(5.0, 5.0, 0.0), attachment=att)
            pub.put(_odometry_bytes(6.0, 5.0, 0.0), attachment=att)  # 1 m ahead in its frame
            def put_bridge():
                router.session.put(bridge.keys[0][1], _odometry_bytes(0.5, 0.0, 0.0))

            put_bridge()
            assert bridge.keys[0][1] == "robot1/odom"
            ps = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                                frame_id="world"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=-1.0, y=3.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=1.0, w=0.0)))
            def put_mocap():
                router.session.put(mocap.keys[0][1],
                                   bytes(TS.serialize_cdr(ps, "geometry_msgs/msg/PoseStamped")),
                                   attachment=att)

            put_mocap()
            # A put can reach the router before a fresh subscriber's declaration does: the
            # idempotent pose readings are re-sent until they arrive (bounded).
            for b, n, again in ((odo, 2, None), (bridge, 1, put_bridge), (mocap, 1, put_mocap)):
                deadline = time.monotonic() + 10.0
                resend = time.monotonic() + 0.5
                while sum(r.received for r in b._robots) < n:
                    assert time.monotonic() < deadline, b.health()
                    if again is not None and time.monotonic() > resend:
                        again()
                        resend = time.monotonic() + 0.5
                    time.sleep(0.01)
            assert odo.drops.counts == {"ros2-pose": 1}
            # frame=odom: the reading at reset() is the start pose, later ones move relative
            # to it (1 m ahead of a robot heading +y is +y in the team's frame).
            odo.reset(start)
            assert odo.pose()[0] == pytest.approx(start[0])
            pub.put(_odometry_bytes(7.0, 5.0, 0.0), attachment=att)
            deadline = time.monotonic() + 10.0
            while odo._robots[0].received < 3:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            assert odo.pose()[0] == pytest.approx([2.0, 2.0, math.pi / 2])
            assert bridge.pose()[0] == pytest.approx(start[0])
            assert bridge.wheels()[0] == pytest.approx([0.2, 0.2])
            assert mocap.pose()[0] == pytest.approx([-1.0, 3.0, -math.pi], abs=1e-9)
        finally:
            for b in (odo, bridge, mocap):
                b.close()


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_ros2_robot_stops_on_its_own_when_the_world_sim_dies(router, watch, tmp_path, teams):
    """Issue 6: the world-sim is SIGKILLed mid-run; the robot's own deadman stops it."""
    import signal

    from faultkit import Team

    team = Team(router.endpoint, tmp_path, team="dead", scenario="E6", robots=3, mode="realtime")
    teams.append(team)
    log = tmp_path / "robot1.jsonl"
    fake_robot(team.group, router.endpoint, "fake1", "/robot1", log)
    team.start(watch)
    world = team.group.start("world", [
        sys.executable, "-m", "world_sim.cli", "--scenario", "E6", "--robots", "3",
        "--mode", "realtime", "--duration", "120", "--dt", "0.1", "--backend", "1=ros2",
        "--out", str(tmp_path / "run"), "--no-figures", *team.common])
    odom: list[tuple[float, tuple[float, ...], tuple[float, ...]]] = []

    def on_odom(sample):
        o = wire.decode_odometry(sample.payload.to_bytes())
        odom.append((time.monotonic(), o.position, o.linear + o.angular))

    sub = router.session.declare_subscriber(
        wire.topic_key("/robot1/odom", "nav_msgs/msg/Odometry"), on_odom)
    try:
        deadline = time.monotonic() + 120.0
        while not (log.exists() and len(log.read_text().splitlines()) > 30):  # commands flow
            assert time.monotonic() < deadline, team.group.tail("world")
            assert world.poll() is None, team.group.tail("world")
            time.sleep(0.1)
        world.send_signal(signal.SIGKILL)
        world.wait(timeout=30)
        killed = time.monotonic()
        deadline = killed + 30.0
        while not [o for o in odom if o[0] > killed + 1.5]:
            assert time.monotonic() < deadline, "no odometry after the world-sim died"
            time.sleep(0.1)
    finally:
        sub.undeclare()
    recs = check_commands(log)
    assert any(any(r["twist"]) for r in recs)  # it was driving before the kill
    # Within the robot's 0.5 s command timeout (plus a period), it stands still.
    still = [o for o in odom if o[0] > killed + 1.0]
    assert still, "no odometry 1 s after the kill"
    assert all(v == (0.0,) * 6 for _, _, v in still)
    first, last = still[0][1], still[-1][1]
    assert math.hypot(last[0] - first[0], last[1] - first[1]) == 0.0
