"""A running team's operations: real processes on a real Zenoh router on loopback.

What an agent subscribes to, a live reshaping and its refusal, the emergency stop, two teams
on one router, and malformed messages on every channel. Every wait is on a liveliness
token, a message or a process exit, with a bound; every process is torn down in a fixture
or a ``finally``, also when the test fails.
"""

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from faultkit import STARTUP_S, Team
from prockit import wait_until
from runkit import assert_same_summary, reference

from shape_server.server import retarget
from swarm_agent.bus import keys, schema
from swarm_agent.bus.client import request_shape
from swarm_agent.core import get_scenario

pytestmark = pytest.mark.zenoh

SWARM = str(Path(sys.executable).parent / "swarm")


# ------------------------------------------------------------------------- key expressions


def test_agent_subscribes_only_to_what_it_needs(router, watch, tmp_path, teams):
    team = Team(router.endpoint, tmp_path, team="subs", scenario="S2", robots=21, mode="lockstep")
    teams.append(team)
    team.group.start("shape", [sys.executable, "-m", "shape_server.cli", "--scenario", "S2",
                               *team.common])
    got: dict[str, str] = {}
    ready = threading.Event()

    def on_diag(sample):
        got["zid"] = schema.decode_health(sample.payload.to_bytes()).zid
        ready.set()

    sub = router.session.declare_subscriber(keys.robot_key("subs", 3, "diag"), on_diag)
    try:
        team.group.start("agent-3", [sys.executable, "-m", "swarm_agent.cli.agent_cmd",
                                     "--id", "3", "--neighbors", "2,4", *team.common])
        watch.wait_for([keys.alive_key("subs", "agent", 3)], timeout=STARTUP_S)
        assert ready.wait(30.0), "no health report from the agent"
    finally:
        sub.undeclare()
    admin = f"@/{router.session.zid()}/router/subscriber/**"
    subscribed = set()
    for reply in router.session.get(admin, timeout=5.0):
        assert reply.ok is not None
        entry = json.loads(reply.ok.payload.to_bytes())
        if got["zid"] in entry["clients"]:
            subscribed.add(str(reply.ok.key_expr).split("/router/subscriber/", 1)[1])
    assert subscribed == {"swarm/subs/robot/3/state", "swarm/subs/robot/2/state",
                          "swarm/subs/robot/4/state", "swarm/subs/robot/3/sensed",
                          "swarm/subs/shape", "swarm/subs/stop", "swarm/subs/roster"}
    # the lean agent process: no typer/pydantic loaded, zenoh's runtimes handed over to one
    # ("app") runtime, no Python thread per subscriber (docs/benchmarks.md, "Distributed")
    pid = team.group.children["agent-3"].pid
    maps = Path(f"/proc/{pid}/maps").read_text()
    assert "pydantic_core" not in maps
    assert "zenoh.abi3.so" in maps
    names = [Path(t, "comm").read_text().strip() for t in Path(f"/proc/{pid}/task").iterdir()]
    assert any(n.startswith("app-") for n in names), names
    assert not any(n.startswith(("rx-", "tx-", "net-", "acc-")) for n in names), names
    assert len(names) <= 6, names  # main, zenoh's worker and blocking threads; was 16


# ------------------------------------------------------------------------- live shape


def test_live_shape_set_reshapes_a_running_team(router, watch, tmp_path, teams):
    team = Team(router.endpoint, tmp_path, team="reshape", scenario="S2", robots=4, mode="lockstep")
    teams.append(team)
    team.start(watch)
    reached = threading.Event()

    def on_tick(sample):
        if schema.decode_tick(sample.payload.to_bytes()).t >= 10.0:
            reached.set()

    sub = router.session.declare_subscriber(keys.tick_key("reshape"), on_tick)
    out = tmp_path / "reshape-run"
    proc = team.start_world(out, duration=60.0, dt=0.1)
    try:
        assert reached.wait(120.0), "the run never reached t = 10 s"
        new = request_shape(router.endpoint, "reshape",
                            schema.ShapeSetRequest(5.0, None, None, None, 5.0), timeout=10.0)
    finally:
        sub.undeclare()
    assert new.seq == 1
    assert new.schedule.profile == "linear"
    assert new.schedule.a_f == 5.0
    assert 10.0 <= new.schedule.t0 < 60.0
    shown = request_shape(router.endpoint, "reshape", None, timeout=10.0)
    assert shown.schedule == new.schedule
    summary, logs = team.finish_world(proc, out, timeout=240)
    # Robot 0 sits at phi = 0, where the slot is (a, 0): the old schedule has a = 8.7 m here.
    assert logs[0]["x_d"][-1] == pytest.approx(5.0)
    assert logs[0]["x"][-1] == pytest.approx(5.0, abs=0.1)
    assert summary["distributed"]["missing_commands"] == 0


def test_shape_set_cli_reports_a_refusal(router, watch, tmp_path, teams):
    team = Team(router.endpoint, tmp_path, team="refuse", scenario="S2", robots=3, mode="lockstep")
    teams.append(team)
    team.group.start("shape", [sys.executable, "-m", "shape_server.cli", "--scenario", "S2",
                               *team.common])
    watch.wait_for([keys.alive_key("refuse", "shape", 0)], timeout=STARTUP_S)
    ok = subprocess.run([SWARM, "shape", "set", "--a", "7", "--ramp-s", "3", "--team", "refuse",
                         "--connect", router.endpoint], capture_output=True, text=True,
                        timeout=60, check=False)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["schedule"]["a_f"] == 7.0
    # Only the server knows the current a and b: a star offset of 50 m alone is its to refuse.
    bad = subprocess.run([SWARM, "shape", "set", "--star-offset", "50", "--team", "refuse",
                          "--connect", router.endpoint],
                         capture_output=True, text=True, timeout=60, check=False)
    assert bad.returncode == 1
    assert "refused" in bad.stderr
    # Given with --a and --b, the CLI refuses it itself, before connecting (exit 2).
    local = subprocess.run([SWARM, "shape", "set", "--a", "1", "--b", "1", "--star-offset", "1",
                            "--team", "refuse", "--connect", router.endpoint],
                           capture_output=True, text=True, timeout=60, check=False)
    assert local.returncode == 2, local.stderr
    assert "must be below a" in local.stderr


# ------------------------------------------------------------------------- emergency stop


def test_swarm_stop_zeroes_every_wheel_until_released(router, watch, tmp_path, teams):
    n = 4
    team = Team(router.endpoint, tmp_path, team="estop", scenario="S2", robots=n, mode="realtime")
    teams.append(team)
    team.start(watch)
    started = threading.Event()
    cmds: list[tuple[float, int, tuple[float, float]]] = []

    def on_tick(sample):
        if schema.decode_tick(sample.payload.to_bytes()).t >= 3.0:
            started.set()

    def on_cmd(sample):
        c = schema.decode_cmd(sample.payload.to_bytes())
        cmds.append((time.monotonic(), c.id, c.wheels))

    subs = [router.session.declare_subscriber(keys.tick_key("estop"), on_tick),
            router.session.declare_subscriber(keys.robot_wildcard("estop", "cmd"), on_cmd)]
    out = tmp_path / "estop-run"
    proc = team.start_world(out, duration=25.0, dt=0.1)
    try:
        assert started.wait(120.0), "the run never reached t = 3 s"
        moving = [w for _, _, w in cmds]
        assert max(abs(v) for w in moving for v in w) > 0.01  # the team was driving
        stop = subprocess.run([SWARM, "stop", "--team", "estop", "--connect", router.endpoint,
                               "--robots", str(n), "--wait-s", "30", "--reason", "test"],
                              capture_output=True, text=True, timeout=90, check=False)
        assert stop.returncode == 0, stop.stderr
        assert f"{n} agent(s) acknowledged" in stop.stdout
        acked = time.monotonic()
        wait_until(lambda: sum(t > acked for t, _, _ in cmds) >= 4 * n, timeout=60,
                   what="commands after the stop")
        after = [w for t, _, w in cmds if t > acked]
        assert all(w == (0.0, 0.0) for w in after)
        rel = subprocess.run([SWARM, "stop", "--release", "--team", "estop", "--connect",
                              router.endpoint, "--robots", str(n), "--wait-s", "30"],
                             capture_output=True, text=True, timeout=90, check=False)
        assert rel.returncode == 0, rel.stderr
        released = time.monotonic()
        wait_until(lambda: any(t > released and w != (0.0, 0.0) for t, _, w in cmds),
                   timeout=60, what="a non-zero command after the release")
    finally:
        for sub in subs:
            sub.undeclare()
    summary, _ = team.finish_world(proc, out, timeout=240)
    assert summary["distributed"]["estop_ticks"] > 0


def test_swarm_stop_without_a_router_is_a_clear_error():
    done = subprocess.run([SWARM, "stop", "--connect", "tcp/127.0.0.1:1", "--wait-s", "0"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 1
    assert "cannot reach a Zenoh router at tcp/127.0.0.1:1" in done.stderr
    assert "Traceback" not in done.stderr


# ------------------------------------------------------------------------- teams


def test_two_teams_on_one_router_do_not_interfere(router, watch, tmp_path, teams):
    a = Team(router.endpoint, tmp_path, team="alpha", scenario="S2", robots=3, mode="lockstep")
    b = Team(router.endpoint, tmp_path, team="bravo", scenario="S4", robots=4, mode="lockstep")
    teams += [a, b]
    a.start(watch)
    b.start(watch)
    pa = a.start_world(tmp_path / "alpha-run", duration=10.0, dt=0.05)
    pb = b.start_world(tmp_path / "bravo-run", duration=10.0, dt=0.05)
    sa, _ = a.finish_world(pa, tmp_path / "alpha-run", timeout=240)
    sb, _ = b.finish_world(pb, tmp_path / "bravo-run", timeout=240)
    assert_same_summary(reference("S2", 3, 10.0), sa)
    assert_same_summary(reference("S4", 4, 10.0), sb)
    for s in (sa, sb):
        assert s["distributed"]["world_drops"] == {}
        assert set(s["distributed"]["agent_drops"].values()) == {0}


# ------------------------------------------------------------------------- bad input


def test_malformed_messages_on_every_channel_are_dropped_counted_and_survived(
        router, watch, tmp_path, teams):
    name, n = "noisy", 3
    team = Team(router.endpoint, tmp_path, team=name, scenario="S2", robots=n, mode="lockstep")
    teams.append(team)
    team.start(watch)
    reached = threading.Event()

    def on_tick(sample):
        try:
            if schema.decode_tick(sample.payload.to_bytes()).k >= 50:
                reached.set()
        except schema.SchemaError:
            pass  # our own garbage on the tick channel

    sub = router.session.declare_subscriber(keys.tick_key(name), on_tick)
    out = tmp_path / "noisy-run"
    proc = team.start_world(out, duration=30.0, dt=0.05)
    s = router.session

    def put(key, payload):  # blocking: zenoh's default for a put drops it when a link's
        # queue is full (a loaded 2-core machine), and every one of these must arrive
        s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    garbage = [b"", b"\xc1\xc1", b"{not msgpack", b"\x00" * 10_000,
               msgpack.packb({"v": 99}), msgpack.packb({"v": 1, "x_m": float("nan")})]
    state = msgpack.unpackb(schema.encode_state(schema.StateMsg(
        0, 10**9, 1.0, 1.0, (0.0, 0.0, 0.0), (0.0, 0.0), 0.0)))
    nan_state = msgpack.packb({**state, "x_m": float("nan")})
    too_fast = schema.encode_cmd(schema.CmdMsg(1, 60, 3.0, 1.0, (15.0, 15.0), 0, None))
    try:
        assert reached.wait(120.0), "the run never reached tick 50"
        for i in range(n):
            for channel in keys.CHANNELS:
                for payload in garbage:
                    put(keys.robot_key(name, i, channel), payload)
            put(keys.robot_key(name, i, "state"), nan_state)
        put(keys.robot_key(name, 1, "cmd"), too_fast)
        for payload in garbage:
            put(keys.shape_key(name), payload)
            put(keys.tick_key(name), payload)
        with pytest.raises(RuntimeError, match="refused"):  # |star offset| >= a
            request_shape(router.endpoint, name,
                          schema.ShapeSetRequest(1.0, 1.0, None, 1.0, 1.0), timeout=5.0)
        for reply in s.get(keys.shape_set_key(name), payload=b"\xc1", timeout=5.0):
            assert reply.err is not None
    finally:
        sub.undeclare()
    summary, _ = team.finish_world(proc, out, timeout=240)
    assert_same_summary(reference("S2", n, 30.0), summary)  # nothing reached an actuator
    d = summary["distributed"]
    assert d["world_drops"]["cmd"] >= n * len(garbage) + 1
    assert d["world_drops"]["diag"] >= n * len(garbage)
    assert d["world_drops"]["shape"] >= len(garbage)
    for i in range(n):  # counted per sender too: each robot's cmd and diag keys
        assert d["world_drops_by_source"][f"robot/{i}/cmd"] >= len(garbage)
        assert d["world_drops_by_source"][f"robot/{i}/diag"] >= len(garbage)
    assert d["world_drops_by_source"]["robot/1/cmd"] >= len(garbage) + 1  # + the too-fast one
    for i in range(n):  # own state, sensed, both neighbours' states and the shape
        assert d["agent_drops"][str(i)] >= 4 * len(garbage)
    assert team.group.exited() == {"world": 0}  # everyone else is still running
    assert watch.alive() >= {keys.alive_key(name, "shape", 0),
                             *(keys.alive_key(name, "agent", i) for i in range(n))}
    shape_log = team.dir / "shape.log"  # the server reads its tick ring every 0.1 s
    wait_until(lambda: "dropped tick message" in shape_log.read_text(), timeout=10.0,
               what="the shape server's log of a malformed tick")


def test_retarget_request_with_impossible_values_is_refused_not_applied():
    s = get_scenario("S4").schedule  # star offset 2 m: b = 1 m would make radii negative
    with pytest.raises(ValueError, match="star_offset"):
        retarget(s, 0.0, a=1.0, b=1.0)
