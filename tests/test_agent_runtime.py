"""The agent's message path: the sensed reading in the state, callbacks, ring channels, failures.

In-process agents on a real router on loopback (``AgentNode`` with a real zenoh session); the
process-level checks (lean imports, zenoh threads) are in tests/test_distributed.py.
"""

import math
import os
import random
import threading
import time

import numpy as np
import pytest

from swarm_agent.agent import RING_SIZE, AgentConfig, AgentNode
from swarm_agent.agent.node import _percentile
from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import (
    LEAN_RUNTIME,
    LivelinessWatch,
    embedded_router,
    open_client,
    use_lean_runtime,
)
from swarm_agent.core import ControllerParams, get_scenario

pytestmark = pytest.mark.zenoh

SHAPE = schema.ShapeMsg(0, 1.0, get_scenario("S2").schedule)


def _state(i, k, *, reading=None, n=21):
    ph = 2 * math.pi * i / n
    return schema.StateMsg(i, k, 0.05 * k, 1.0, (8 * math.cos(ph), 8 * math.sin(ph), ph + 1.5),
                           (0.1, 0.1), ph, reading)


# ---------------------------------------------------------------------------- pure parts


def test_percentile_matches_numpy():
    rng = random.Random(3)
    for n in (1, 2, 3, 10, 2000):
        x = [rng.expovariate(1.0) for _ in range(n)]
        for p in (0, 1, 37.5, 50, 99, 100):
            assert _percentile(sorted(x), p) == pytest.approx(float(np.percentile(x, p)),
                                                              rel=1e-12, abs=0.0)


def test_lean_runtime_keeps_a_runtime_the_user_chose(monkeypatch):
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 2))")
    assert not use_lean_runtime()
    assert __import__("os").environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 2))"
    monkeypatch.setenv("ZENOH_RUNTIME", "")  # empty would make zenoh panic: replaced
    assert use_lean_runtime()
    assert __import__("os").environ["ZENOH_RUNTIME"] == LEAN_RUNTIME
    monkeypatch.delenv("ZENOH_RUNTIME")
    assert use_lean_runtime()


def test_state_carries_the_sensed_reading_bit_exactly():
    for reading in (schema.Reading((0.1 + 0.2, -7.0), 5.0), schema.Reading(None, 2.5), None):
        msg = _state(3, 17, reading=reading)
        assert schema.decode_state(schema.encode_state(msg)) == msg


@pytest.mark.parametrize(("sensed", "words"), [
    ("x", "sensed must be a map"),
    ({"found": False, "x_m": 1.0, "y_m": None, "range_m": 5.0}, "sensed: x_m and y_m must be nil"),
    ({"found": True, "x_m": 1.0, "y_m": None, "range_m": 5.0}, "sensed: y_m must be a number"),
    ({"found": 1, "x_m": None, "y_m": None, "range_m": 5.0}, "sensed: found must be a boolean"),
    ({"found": False, "x_m": None, "y_m": None, "range_m": -1.0}, "sensed: range_m must be"),
    ({"found": True, "x_m": math.nan, "y_m": 0.0, "range_m": 5.0}, "sensed: x_m must be finite"),
])
def test_state_with_a_bad_reading_is_rejected(sensed, words):
    import msgpack

    d = msgpack.unpackb(schema.encode_state(_state(3, 17)))
    with pytest.raises(schema.SchemaError, match=words.replace("(", r"\(")):
        schema.decode_state(msgpack.packb({**d, "sensed": sensed}))


# ---------------------------------------------------------------------------- live agents


@pytest.fixture(scope="module")
def bus():
    with embedded_router() as r, open_client(r.endpoint) as s:
        yield r, s


def _agent(bus, team, mode, **kw):
    r, s = bus
    a = AgentNode(AgentConfig(robot_id=1, neighbors=(0, 2), connect=r.endpoint, mode=mode,
                           team=team, params=ControllerParams(gains="fixed"), **kw), s, None)
    a.shape = SHAPE
    return a


_MARKS = r"""
import json, threading, time
import zenoh
from swarm_agent.bus.session import direct_callback, embedded_router, open_client

def marks(r, s, handler, key, n=20):
    # per zenoh thread: what a thread-local mark set by the previous callback reads as
    local, seen, done = threading.local(), {}, threading.Event()
    def cb(sample):
        seen.setdefault(threading.get_ident(), []).append(getattr(local, "mark", None))
        local.mark = sample.payload.to_bytes().decode()
        if sum(map(len, seen.values())) >= n:
            done.set()
    sub = r.session.declare_subscriber(key, handler(cb))
    deadline, i = time.monotonic() + 20.0, 0
    while not done.is_set():  # until n arrived (the first puts may precede the route)
        assert time.monotonic() < deadline, "callbacks never arrived"
        s.put(key, str(i).encode())
        i += 1
        done.wait(0.02)
    sub.undeclare()
    return list(seen.values())

with embedded_router() as r, open_client(r.endpoint) as s:
    plain = marks(r, s, lambda cb: zenoh.handlers.Callback(cb, indirect=False), "t/plain")
    kept = marks(r, s, direct_callback, "t/kept")
print(json.dumps({"plain": plain, "kept": kept}))
"""


def test_a_direct_callback_keeps_its_threads_python_state():
    """A direct callback's zenoh thread keeps one Python thread state across callbacks.

    zenoh enters Python from its own threads; without a kept state each callback gets a new
    one (a fresh data stack mapped and unmapped, its thread-locals lost). In a fresh
    interpreter: zenoh's threads are shared by every session of a process, and once kept a
    thread's state stays (the plain contrast must come first).
    """
    import json
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _MARKS], capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert all(m is None for marks in got["plain"] for m in marks), got["plain"]  # zenoh's own
    assert any(len(marks) >= 2 for marks in got["kept"])
    for marks in got["kept"]:  # after its first callback, a thread sees its last mark
        assert marks[0] is None, marks
        assert None not in marks[1:], marks


def _cmds(session, team):
    """Commands of robot 1 as they arrive (list), and an event set on each."""
    got, ev = [], threading.Event()

    def on_cmd(sample):
        got.append(schema.decode_cmd(sample.payload.to_bytes()))
        ev.set()

    return got, ev, session.declare_subscriber(keys.robot_key(team, 1, "cmd"), on_cmd)


@pytest.fixture
def live(bus):
    """Agents and command listeners on the bus; all of them undeclared at teardown."""
    made = []

    def agent(team, mode, **kw):
        a = _agent(bus, team, mode, **kw)
        made.append(a)
        return a

    def cmds(team):
        got, ev, sub = _cmds(bus[1], team)
        made.append(sub)
        return got, ev

    yield agent, cmds
    for m in made:
        for sub in (m.subs.values() if isinstance(m, AgentNode) else (m,)):
            sub.undeclare()


def _wait(cond, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_lockstep_answers_from_the_reading_in_its_own_state(bus, live):
    _, s = bus
    agent, cmds = live
    a = agent("ls-reading", "lockstep")
    got, _ = cmds("ls-reading")
    for i in (0, 2):
        s.put(keys.robot_key("ls-reading", i, "state"), schema.encode_state(_state(i, 5)))
    assert a.counters["commands"] == 0  # own state still missing
    own = _state(1, 5, reading=schema.Reading((8.3, 1.0), 5.0))
    s.put(keys.robot_key("ls-reading", 1, "state"), schema.encode_state(own))
    _wait(lambda: got)  # answered in zenoh's thread, no sensed message needed
    assert got[0].k == 5
    assert a.counters["commands"] == 1
    assert a.sensed is not None
    assert a.sensed.msg.obstacle == (8.3, 1.0)
    assert max(abs(w) for w in got[0].wheels) <= 2.2


def test_lockstep_still_takes_a_separate_sensed_message(bus, live):
    """A robot driver may publish its sonar on .../sensed (docs/protocol.md)."""
    _, s = bus
    agent, cmds = live
    a = agent("ls-sensed", "lockstep")
    got, _ = cmds("ls-sensed")
    for i in (0, 2, 1):  # no reading in any state
        s.put(keys.robot_key("ls-sensed", i, "state"), schema.encode_state(_state(i, 9)))
    _wait(lambda: all(h is not None and h.msg.k == 9 for h in (a.own, a.prev, a.next)))
    with a.lock:  # a tick is answered under the lock, in the thread that completes it
        assert a.counters["commands"] == 0  # waits for the sensed message of tick 9
        assert a.latch.complete() is None
    s.put(keys.robot_key("ls-sensed", 1, "sensed"),
          schema.encode_sensed(schema.SensedMsg(1, 9, 0.45, 1.0, None, 5.0)))
    _wait(lambda: got)
    assert got[0].k == 9


def test_bad_data_in_zenohs_thread_is_counted_and_a_failure_reaches_the_main_loop(bus, live):
    _, s = bus
    agent, _ = live
    a = agent("ls-fail", "lockstep")
    s.put(keys.robot_key("ls-fail", 0, "state"), b"\xc1garbage")
    s.put(keys.robot_key("ls-fail", 2, "state"), schema.encode_state(_state(3, 1)))  # wrong id
    _wait(lambda: a.drops.counts.get("state", 0) == 2)
    assert a.failure is None
    a.drain(timeout=0.0)  # nothing wrong: returns

    def broken(*_args):
        raise ZeroDivisionError("boom")

    a.lockstep = broken  # an unexpected error while handling data in zenoh's thread
    s.put(keys.robot_key("ls-fail", 1, "state"), schema.encode_state(_state(1, 2)))
    _wait(lambda: a.failure is not None)
    with pytest.raises(RuntimeError, match="message handling failed"):
        a.drain(timeout=0.0)


def test_realtime_takes_data_from_ring_channels_once_per_cycle(bus, live):
    _, s = bus
    agent, cmds = live
    a = agent("rt-ring", "realtime")
    got, ev = cmds("rt-ring")
    assert set(a.rings) == {keys.robot_key("rt-ring", i, ch)
                            for i, ch in ((1, "state"), (0, "state"), (2, "state"),
                                          (1, "sensed"))}
    for k in (1, 2):
        for i in (0, 2, 1):
            s.put(keys.robot_key("rt-ring", i, "state"),
                  schema.encode_state(_state(i, k, reading=schema.Reading(None, 5.0)
                                             if i == 1 else None)))
    s.put(keys.robot_key("rt-ring", 0, "state"), b"\xc1")  # counted when taken
    taken = 0
    deadline = time.monotonic() + 20.0
    while taken < 7 and time.monotonic() < deadline:
        with a.lock:
            taken += a.poll(time.monotonic())
        time.sleep(0.02)
    assert taken == 7  # every message waited in a ring: none was handled on arrival
    assert a.own.msg.k == 2
    assert a.prev.msg.k == 2
    assert a.next.msg.k == 2
    assert a.drops.counts["state"] == 1
    with a.lock:
        a.realtime(time.monotonic())
    assert ev.wait(20.0)
    assert got[0].k == 2
    assert got[0].diag is not None


def test_realtime_ring_keeps_the_newest_when_flooded(bus, live):
    _, s = bus
    agent, _ = live
    a = agent("rt-flood", "realtime")
    key = keys.robot_key("rt-flood", 0, "state")
    for k in range(1, 3 * RING_SIZE + 1):
        s.put(key, schema.encode_state(_state(0, k)))
    time.sleep(0.5)
    with a.lock:
        taken = a.poll(time.monotonic())
    assert 1 <= taken <= RING_SIZE
    assert a.counters["ring_full"] == (1 if taken == RING_SIZE else 0)
    _wait(lambda: a.poll(time.monotonic()) == 0 and a.prev.msg.k == 3 * RING_SIZE)


def test_control_messages_wait_in_one_slot_per_channel(bus, live):
    """A flood on a control channel neither grows a queue nor pushes the stop back."""
    _, s = bus
    agent, _ = live
    a = agent("ctl-slots", "lockstep")
    team = "ctl-slots"
    for n in range(500):
        s.put(keys.shape_key(team), schema.encode_shape(schema.ShapeMsg(n, 1.0, SHAPE.schedule)))
        s.put(keys.stop_key(team), b"\xc1")  # invalid: dropped, never evicts a valid stop
    s.put(keys.stop_key(team), schema.encode_stop(schema.StopMsg(True, 1.0, "test", "flood")))
    _wait(lambda: a.drops.counts.get("stop", 0) == 500 and "stop" in a.slots)
    with a.lock:
        assert set(a.slots) == {"shape", "stop"}  # one slot each, the newest valid message
        assert a.slots["shape"][0].seq == 499
    assert a.drain(timeout=0.0)
    assert a.estop
    assert a.counters["estop"] == 1
    assert a.shape.seq == 499
    assert not a.slots
    assert not a.drain(timeout=0.0)


# ---------------------------------------------------------------------------- its launcher


def _ended(pid):
    """True once ``pid`` has exited (gone, or a zombie nobody reaped yet)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            stat = fh.read()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


_LAUNCHER = ("import os, subprocess, sys, time\n"
             "subprocess.Popen(sys.argv[1:] + ['--parent-pid', str(os.getpid())])\n"
             "time.sleep(600)\n")


@pytest.mark.parametrize("ready", [True, False], ids=["running", "waiting-for-its-shape"])
def test_an_agent_whose_launcher_died_stops_on_its_own(bus, tmp_path, ready):
    """No thread watches the parent: the loop (or the wait for a shape) notices it."""
    import json
    import signal
    import subprocess
    import sys

    from prockit import processes_of, stop_group, wait_until

    r, s = bus
    team = f"orphan-{int(ready)}"
    cfg = tmp_path / "team.json"
    cfg.write_text(json.dumps({"team": team, "connect": r.endpoint, "ready_timeout_s": 300}))
    shape = None
    if ready:  # a queryable stands in for the shape server
        shape = s.declare_queryable(keys.shape_key(team), lambda q: q.reply(
            keys.shape_key(team), schema.encode_shape(SHAPE)))
    launcher = subprocess.Popen([sys.executable, "-c", _LAUNCHER, sys.executable, "-m",
                                 "swarm_agent.cli.agent_cmd", "--id", "0", "--robots", "3",
                                 "--mode", "realtime", "--gains", "fixed", "--config", str(cfg)],
                                start_new_session=True)
    try:
        agent = wait_until(lambda: processes_of(launcher.pid), timeout=60.0,
                           what="the agent to start")[0][0]
        if ready:
            with LivelinessWatch(s, keys.alive_key(team, "agent", 0)) as watch:
                watch.wait_for([keys.alive_key(team, "agent", 0)], timeout=120.0)
        os.kill(launcher.pid, signal.SIGKILL)  # the launcher dies; its agent is orphaned
        launcher.wait(timeout=20)
        wait_until(lambda: _ended(agent), timeout=20.0, what="the orphaned agent to stop")
    finally:
        stop_group(launcher, grace=0.0)  # the agent shares the launcher's group
        if shape is not None:
            shape.undeclare()


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_stop_is_acknowledged_at_once_not_at_the_next_report(bus, mode):
    """An engaged or released stop is reported in a health message when it is applied."""
    from swarm_agent.agent import run_agent

    r, s = bus
    team = f"ack-{mode}"
    shape = s.declare_queryable(keys.shape_key(team), lambda q: q.reply(
        keys.shape_key(team), schema.encode_shape(SHAPE)))
    reports, ev = [], threading.Event()

    def on_diag(sample):
        reports.append(schema.decode_health(sample.payload.to_bytes()).counters["estop"])
        ev.set()

    diag = s.declare_subscriber(keys.robot_key(team, 1, "diag"), on_diag)
    stop = threading.Event()
    cfg = AgentConfig(robot_id=1, neighbors=(0, 2), connect=r.endpoint, mode=mode, team=team,
                      params=ControllerParams(gains="fixed"), health_period_s=3600.0)
    runner = threading.Thread(target=run_agent, args=(cfg,), kwargs={"stop": stop}, daemon=True)
    runner.start()
    try:
        with LivelinessWatch(s, keys.alive_key(team, "agent", 1)) as watch:
            watch.wait_for([keys.alive_key(team, "agent", 1)], timeout=60.0)
        assert ev.wait(20.0)  # the first report, at the start
        for engaged in (True, False):
            ev.clear()
            n = len(reports)
            s.put(keys.stop_key(team), schema.encode_stop(schema.StopMsg(engaged, 1.0, "t", "ack")))
            assert ev.wait(10.0), "no report within 10 s; the next periodic one is an hour away"
            assert reports[n] == int(engaged)
    finally:
        stop.set()
        runner.join(timeout=20.0)
        diag.undeclare()
        shape.undeclare()
    assert not runner.is_alive()
