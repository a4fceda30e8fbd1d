"""The console's model, its control checks, its WebSocket and ``swarm run --console``."""

import asyncio
import json
import math
import os
import subprocess
import urllib.error
import urllib.request

import aiohttp
import numpy as np
import pytest
from console_helpers import SWARM, ConsoleProcess
from prockit import end_run, wait_until

from swarm_agent.bus import schema
from swarm_agent.bus.session import embedded_router, free_tcp_port
from swarm_agent.console import TeamView
from swarm_agent.console.server import shape_request
from swarm_agent.core import ShapeSchedule, shape_state, slot_angles, slots


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def _state(i, k, x, y, th=0.0, phi=0.0):
    return schema.StateMsg(i, k, 0.1 * k, 1.0, (x, y, th), (0.0, 0.0), phi)


def _cmd(i, k, q_d, *, saturated=False, contrib=(0.0, 0.5, 0.0)):
    diag = schema.CmdDiag(q_d, (0.0,) * 3, (0.0,) * 3, (1.0,) * 3, (1.0,) * 3, contrib,
                          contrib[0] > 0, saturated, False, 1.0)
    return schema.CmdMsg(i, k, 0.1 * k, 1.0, (0.3, -0.2), 0, diag)


def test_snapshot_metrics_states_and_saturation_events():
    clock = Clock()
    view = TeamView("t", stale_s=0.5, clock=clock)
    view.on_alive("swarm/t/alive/agent/0", True)
    view.on_alive("swarm/t/alive/agent/1", True)
    view.on_state(0, _state(0, 1, 3.0, 4.0))
    view.on_state(1, _state(1, 1, 0.0, 0.0))
    view.on_cmd(0, _cmd(0, 1, (0.0, 4.0, 0.0)))  # 3 m from its slot
    view.on_cmd(1, _cmd(1, 1, (0.0, 1.0, 0.0), saturated=True))  # 1 m
    for k in (2, 3, 4, 5):  # robot 1: saturated at 1, 2 and 5: two rising edges
        view.on_cmd(1, _cmd(1, k, (0.0, 1.0, 0.0), saturated=k in (2, 5)))
    view.on_cmd(1, _cmd(1, 5, (0.0, 1.0, 0.0), saturated=True))  # a re-sent command: no edge
    f = view.snapshot()
    m = f["metrics"]
    assert m["mean_slot_error"] == pytest.approx(2.0)
    assert m["max_slot_error"] == pytest.approx(3.0)
    assert m["min_separation"] == pytest.approx(5.0)
    assert m["saturation_events"] == 2
    r0, r1 = f["robots"]
    assert r0["alive"]
    assert not r0["stale"]
    assert r0["tasks"] == [False, True, False]
    assert r1["saturated"]
    json.dumps(f, allow_nan=False)  # JSON-ready
    clock.now += 1.0  # no new state for 1 s: stale; a lost token: not alive
    view.on_alive("swarm/t/alive/agent/1", False)
    f = view.snapshot()
    assert f["robots"][0]["stale"]
    assert not f["robots"][1]["alive"]
    assert f["metrics"]["live"] == 0
    assert f["metrics"]["mean_slot_error"] is None


def test_curve_and_slots_come_from_the_core_shape():
    view = TeamView("t")
    sched = ShapeSchedule(a_i=6.0, a_f=6.0, b_i=4.0, b_f=4.0, m_i=0.5, m_f=0.5, star_lobes=4,
                          star_offset_i=1.0, star_offset_f=1.0, center_x=2.0, rotation=0.3)
    view.on_shape(schema.ShapeMsg(3, 1.0, sched))
    phi = slot_angles(5)
    for i in range(5):  # no diagnostics: the slot is computed from the schedule
        view.on_state(i, _state(i, 0, 0.0, float(i), phi=float(phi[i])))
    f = view.snapshot()
    want = slots(shape_state(sched, 0.0), phi, scale_floor=0.05)
    for r, p in zip(f["robots"], want.pos, strict=True):
        assert r["slot"][:2] == pytest.approx(p, abs=6e-4)
    curve = np.array(f["curve"])
    dense = slots(shape_state(sched, 0.0), np.linspace(0, 2 * np.pi, len(curve)), scale_floor=0.05)
    assert curve == pytest.approx(dense.pos, abs=6e-4)
    assert f["shape"]["seq"] == 3
    assert f["shape"]["center"] == [2.0, 0.0]
    view.on_shape(schema.ShapeMsg(2, 1.0, ShapeSchedule()))  # an older seq is ignored
    assert view.snapshot()["shape"]["seq"] == 3


def test_shape_controls_are_checked_before_they_leave_the_console():
    req = shape_request({"op": "shape", "a": "5", "center_x": 1.5, "rotation": "0.2",
                         "ramp_s": "3"})
    assert (req.a, req.b, req.center_x, req.rotation, req.ramp_s) == (5.0, None, 1.5, 0.2, 3.0)
    for bad, word in (({"m": "50"}, "m must be"), ({"a": "nan"}, "a must be finite"),
                      ({"a": "x"}, "a must be a number"), ({"a": True}, "a must be a number"),
                      ({"center_y": 1e9}, "center_y_m"), ({"rotation": "1e3"}, "rotation_rad"),
                      ({}, "at least one"), ({"a": 5, "ramp_s": -1}, "ramp_s")):
        with pytest.raises(ValueError, match=word):
            shape_request({"op": "shape", **bad})


def test_shape_set_request_carries_centre_and_rotation():
    from shape_server.server import retarget

    req = schema.ShapeSetRequest(None, None, None, None, 0.0, 1.0, -2.0, 0.5)
    assert schema.decode_shape_set(schema.encode_shape_set(req)) == req
    old = schema.ShapeSetRequest(7.0, None, None, None, 3.0)  # no centre: as before
    assert schema.decode_shape_set(schema.encode_shape_set(old)) == old
    s = ShapeSchedule(center_vx=0.1, rotation_rate=0.01)
    new = retarget(s, 10.0, center_x=1.0, center_y=-2.0, rotation=0.5, ramp_s=0.0)
    st = shape_state(new, 10.0)
    assert st.center == (1.0, -2.0)
    assert st.rotation == 0.5
    assert new.center_vx == 0.1
    assert new.rotation_rate == 0.01
    kept = retarget(s, 10.0, a=5.0)
    assert shape_state(kept, 10.0).center == pytest.approx((1.0, 0.0))


def test_the_form_and_the_wire_carry_the_star_lobes():
    from shape_server.server import retarget

    req = shape_request({"star_lobes": "5", "star_offset": "1.5", "ramp_s": "0"})
    assert (req.star_lobes, req.star_offset) == (5, 1.5)
    assert schema.decode_shape_set(schema.encode_shape_set(req)) == req
    for bad in ("2.5", "65", "-1"):
        with pytest.raises(ValueError, match="star_lobes"):
            shape_request({"star_lobes": bad})
    s = ShapeSchedule(star_lobes=0, star_offset_i=0.0, star_offset_f=0.0)
    new = retarget(s, 10.0, star_lobes=5, star_offset=1.5, ramp_s=0.0)
    assert shape_state(new, 10.0).star_lobes == 5
    assert retarget(new, 11.0, a=4.0).star_lobes == 5  # kept when not given


@pytest.mark.zenoh
def test_bad_controls_are_refused_and_the_console_keeps_serving():
    async def talk(console, messages):
        async with aiohttp.ClientSession() as s, s.ws_connect(
                f"{console.base}ws?token={console.token}", origin=console.origin) as ws:
            first = json.loads((await ws.receive()).data)
            replies = []
            for m in messages:
                await ws.send_str(m)
                while True:
                    msg = json.loads((await ws.receive(timeout=60)).data)
                    if msg.get("type") == "reply":
                        replies.append(msg)
                        break
            return first, replies

    with embedded_router() as router:
        console = ConsoleProcess(router.endpoint, "bad")
        try:
            first, replies = asyncio.run(talk(console, [
                "{not json", json.dumps([1, 2]), json.dumps({"op": "fly"}),
                json.dumps({"op": "shape", "m": math.inf}),
                json.dumps({"op": "shape", "a": 5}),  # valid, but no shape server answers
                json.dumps({"op": "stop_team"}),  # the console started no team
                json.dumps({"op": "start", "robots": 1}),
            ]))
            assert first["team"] == "bad"
            assert first["robots"] == []
            assert [r["ok"] for r in replies] == [False] * 7
            assert "no shape server answered" in replies[4]["message"]
            assert "did not start the team" in replies[5]["message"]
            assert "robots must be in [2, 200]" in replies[6]["message"]
            assert console.frame()["team"] == "bad"  # still serving
            assert console.proc.poll() is None
        finally:
            console.close()
    assert console.proc.returncode == 0


TOKEN = "test-token-of-this-run-0123456789"


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize("secure", [False, True], ids=["open", "secure"])
def test_swarm_run_console_serves_the_run(tmp_path, secure):
    # Under --secure the console connects over mutual TLS with the operator's certificate,
    # and the router's access control lets the operator watch the whole team.
    port = free_tcp_port()
    proc = subprocess.Popen([SWARM, "run", "E5", "--robots", "3", "--duration", "20",
                             "--mode", "realtime", "--dt", "0.1", "--no-figures", "--quiet",
                             "--console", "--console-port", str(port), "--out",
                             str(tmp_path / "run"), "--team", "withconsole",
                             *(["--secure"] if secure else [])],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,
                            env={**os.environ, "SWARM_CONSOLE_TOKEN": TOKEN})
    url = f"http://127.0.0.1:{port}/"
    try:
        def frame():
            try:
                with urllib.request.urlopen(f"{url}api/frame?token={TOKEN}", timeout=5) as r:
                    f = json.loads(r.read())
            except OSError:
                return None
            return f if len([r for r in f["robots"] if r["pose"]]) == 3 else None

        f = wait_until(frame, timeout=150, what="the run's console to show 3 robots", poll=0.5)
        assert f["team"] == "withconsole"
        assert f["processes"]["world"]
        assert f["processes"]["agents"] == 3
        t0 = f["t"]
        wait_until(lambda: (g := frame()) is not None and g["t"] > t0 + 1.0, timeout=60,
                   what="team time to advance", poll=0.5)
        with pytest.raises(urllib.error.HTTPError, match="403"):  # no token, no data
            urllib.request.urlopen(url + "api/frame", timeout=5)
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err
        assert f"console: {url}?token={TOKEN}" in out
    finally:  # the run tears its team and console down on SIGTERM
        end_run(proc, grace=60.0)
    with pytest.raises(urllib.error.URLError, match="refused"):  # gone with the run
        urllib.request.urlopen(url, timeout=5)


def test_a_recording_that_is_not_one_is_one_line_exit_2(tmp_path):
    short = tmp_path / "short.mcap"
    short.write_bytes(b"abc")  # shorter than MCAP's magic
    for target in (short, tmp_path / "missing"):
        done = subprocess.run([SWARM, "console", "--recording", str(target), "--port", "0"],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, done.stderr
        assert "Traceback" not in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
