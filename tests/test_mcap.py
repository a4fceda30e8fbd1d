"""Recordings: export, live record and replay, checked against the run's own logs.

The MCAP files are read back with the ``mcap`` package's own reader.
"""

import json
import math
import subprocess

import pytest
from console_helpers import SWARM, ConsoleProcess
from mcap.reader import make_reader
from prockit import end_run, wait_until

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import LivelinessWatch, embedded_router
from swarm_agent.core import ControllerParams, RobotParams, get_scenario
from swarm_agent.record import export_run_dir, iter_raw, team_of_recording
from world_sim.engine import simulate
from world_sim.rundir import read_run_dir, write_run_dir
from world_sim.summary import summarize

ROBOTS, DURATION, DT = 4, 4.0, 0.1


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A small in-process run (E5, 4 robots, 4 s) written as a run directory."""
    out = tmp_path_factory.mktemp("run")
    sc, params, robot = get_scenario("E5"), ControllerParams(gains="fixed"), RobotParams()
    log = simulate(sc, robots=ROBOTS, duration=DURATION, dt=DT, seed=0, params=params,
                   robot=robot, rulebase=None)
    summary = summarize(log, scenario=sc, robots=ROBOTS, duration=DURATION, dt=DT, seed=0,
                        params=params, robot=robot)
    return write_run_dir(out, log, summary, figures=False, gif=False)


def _read(path):
    """Every message of an MCAP file: (topic, schema name, schema encoding, encoding, data)."""
    with open(path, "rb") as fh:
        return [(ch.topic, sc.name if sc else None, sc.encoding if sc else None,
                 ch.message_encoding, msg.data)
                for sc, ch, msg in make_reader(fh).iter_messages(log_time_order=True)]


def _by_k(path, team, channel, decode):
    """Decoded raw messages of one channel, per robot, keyed by tick (first one kept)."""
    out = {}
    for key, payload, _ in iter_raw(path):
        parts = keys.parse_robot_key(key)
        if parts is not None and parts[0] == team and parts[2] == channel:
            msg = decode(payload)
            out.setdefault(msg.id, {}).setdefault(msg.k, msg)
    return out


def test_export_round_trips_through_the_mcap_reader(run_dir, tmp_path):
    out = tmp_path / "run.mcap"
    done = subprocess.run([SWARM, "export", str(run_dir), "--mcap", "--out", str(out),
                           "--team", "lab"], capture_output=True, text=True, timeout=120,
                          check=False)
    assert done.returncode == 0, done.stderr
    _, logs = read_run_dir(run_dir)
    T = len(logs[0]["t"])
    assert round(DURATION / DT) + 1 == T
    msgs = _read(out)
    count = {}
    for topic, *_ in msgs:
        count[topic] = count.get(topic, 0) + 1
    for i in range(ROBOTS):
        for ch in ("state", "cmd"):
            assert count[f"swarm/lab/robot/{i}/{ch}"] == T
        assert count[f"/robot/{i}/pose"] == T
        assert count[f"/robot/{i}/slot"] == T
        assert count[f"/robot/{i}/diag"] == T
    assert count["swarm/lab/tick"] == count["/team/scene"] == count["/team/poses"] == T
    assert team_of_recording(out) == "lab"
    # Contents: the raw messages carry the logged values exactly (float64 both ways).
    states = _by_k(out, "lab", "state", schema.decode_state)
    cmds = _by_k(out, "lab", "cmd", schema.decode_cmd)
    for i, g in enumerate(logs):
        assert sorted(states[i]) == list(range(T))
        for k in range(T):
            assert states[i][k].q == (g["x"][k], g["y"][k], g["theta"][k])
            assert cmds[i][k].wheels == (g["vL"][k], g["vR"][k])
            assert cmds[i][k].diag.q_d == (g["x_d"][k], g["y_d"][k], g["theta_d"][k])
            assert cmds[i][k].diag.saturated == bool(g["saturated"][k])
    # The Foxglove channels: foxglove-sdk's protobuf schemas, declared JSON for the plots.
    kinds = {topic: (name, enc, menc) for topic, name, enc, menc, _ in msgs}
    assert kinds["/robot/0/pose"] == ("foxglove.PoseInFrame", "protobuf", "protobuf")
    assert kinds["/team/poses"] == ("foxglove.PosesInFrame", "protobuf", "protobuf")
    assert kinds["/team/scene"] == ("foxglove.SceneUpdate", "protobuf", "protobuf")
    assert kinds["/robot/0/wheels"] == ("swarm.Wheels", "jsonschema", "json")
    assert kinds["swarm/lab/robot/0/state"] == ("swarm.bus.state", "jsonschema", "msgpack")
    decoded = _decoded(out)
    last = [m for t, m in decoded if t == "/robot/2/pose"][-1].pose
    assert last.position.x == logs[2]["x"][-1]
    heading = 2.0 * math.atan2(last.orientation.z, last.orientation.w)
    assert math.remainder(heading - logs[2]["theta"][-1], 2 * math.pi) == pytest.approx(0, abs=1e-12)
    diags = [json.loads(d) for t, *_, d in msgs if t == "/robot/1/diag"]
    err = math.hypot(logs[1]["x"][-1] - logs[1]["x_d"][-1], logs[1]["y"][-1] - logs[1]["y_d"][-1])
    assert diags[-1]["slot_error"] == pytest.approx(err, rel=1e-12)
    errs = [json.loads(d) for t, *_, d in msgs if t == "/robot/1/slot_error"]
    assert errs[-1]["slot_error"] == pytest.approx(err, rel=1e-12)
    wheels = [json.loads(d) for t, *_, d in msgs if t == "/robot/3/wheels"]
    assert [(w["v_l"], w["v_r"]) for w in wheels] == list(zip(logs[3]["vL"], logs[3]["vR"],
                                                              strict=True))
    assert all(w["limit"] == 2.2 for w in wheels)
    scene = [m for t, m in decoded if t == "/team/scene"][-1]
    ids = {e.id: e for e in scene.entities}
    assert len(ids["robots"].cylinders) == len(ids["robots"].arrows) == ROBOTS
    assert [tx.text for tx in ids["robots"].texts] == [str(i) for i in range(ROBOTS)]
    assert {e.frame_id for e in scene.entities} == {"world"}
    assert len(ids["slots"].spheres) == ROBOTS
    assert len(ids["target_curve"].lines[0].points) > 100
    assert len(ids["trails"].lines) == ROBOTS


def _decoded(path):
    """(topic, decoded protobuf message) of every protobuf channel, by the mcap reader."""
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        topics = [ch.topic for ch in reader.get_summary().channels.values()
                  if ch.message_encoding == "protobuf"]
        return [(ch.topic, m) for _, ch, _, m in reader.iter_decoded_messages(
            topics=topics, log_time_order=True)]


def test_every_channel_has_a_schema_that_declares_its_fields_and_every_message_fits(
        run_dir, tmp_path):
    import jsonschema
    import msgpack

    out = tmp_path / "run.mcap"
    seen = []
    export_run_dir(run_dir, out, team="lab", progress=lambda k, n: seen.append((k, n)))
    T = round(DURATION / DT) + 1
    assert seen == [(k, T) for k in range(1, T + 1)]  # swarm export's progress bar
    checked = {}
    with open(out, "rb") as fh:
        summary = make_reader(fh).get_summary()
    validators = {}
    for sc in summary.schemas.values():
        assert sc.encoding in ("jsonschema", "protobuf"), sc
        if sc.encoding == "jsonschema":
            body = json.loads(sc.data)
            jsonschema.Draft202012Validator.check_schema(body)
            assert body["properties"], sc.name  # fields declared, not {"type": "object"}
            validators[sc.id] = jsonschema.Draft202012Validator(body)
    for ch in summary.channels.values():
        assert ch.schema_id != 0, ch.topic  # every channel has a schema
    with open(out, "rb") as fh:
        for sc, ch, msg in make_reader(fh).iter_messages():
            if ch.message_encoding == "protobuf":
                continue  # parsed against its schema below
            assert ch.message_encoding in ("json", "msgpack"), ch
            data = json.loads(msg.data) if ch.message_encoding == "json" else msgpack.unpackb(
                msg.data, raw=False)
            validators[sc.id].validate(data)
            checked[sc.name] = checked.get(sc.name, 0) + 1
    from google.protobuf.unknown_fields import UnknownFieldSet

    decoded = _decoded(out)
    for _, m in decoded:  # strictly: every field of the bytes is one the schema declares
        assert len(UnknownFieldSet(m)) == 0, m
    protos = {type(m).DESCRIPTOR.full_name for _, m in decoded}
    assert protos == {"foxglove.PoseInFrame", "foxglove.PosesInFrame", "foxglove.SceneUpdate"}
    assert set(checked) >= {"swarm.bus.state", "swarm.bus.cmd", "swarm.bus.tick",
                            "swarm.bus.shape", "swarm.Wheels", "swarm.SlotError",
                            "swarm.TaskActivity", "swarm.Gains", "swarm.RobotDiag",
                            "swarm.TeamMetrics", "swarm.Shape"}
    # A field the writer would add without declaring it fails (additionalProperties false).
    wheels = json.loads(next(sc for sc in summary.schemas.values()
                             if sc.name == "swarm.Wheels").data)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"t": 0.0, "k": 0, "v_l": 0.0, "v_r": 0.0, "limit": 2.2,
                             "undeclared": 1}, wheels)


def test_export_refuses_an_incomplete_run_dir(tmp_path):
    (tmp_path / "robot_00.csv").write_text("t\n0\n")
    done = subprocess.run([SWARM, "export", str(tmp_path), "--mcap"], capture_output=True,
                          text=True, timeout=60, check=False)
    assert done.returncode == 1
    assert "no summary.json" in done.stderr


@pytest.mark.zenoh
def test_live_record_matches_the_runs_logs(tmp_path):
    """Record a real lockstep team; every state and command equals the run's logs."""
    from faultkit import Team

    with embedded_router() as router, LivelinessWatch(router.session, "swarm/**") as watch:
        team = Team(router.endpoint, tmp_path, team="rec", scenario="E5", robots=3, mode="lockstep")
        rec = None
        try:
            team.start(watch)
            out = tmp_path / "rec.mcap"
            rec = subprocess.Popen([SWARM, "record", "--team", "rec", "--connect",
                                    router.endpoint, "--out", str(out), "--until-final"],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   start_new_session=True)
            first = rec.stdout.readline()  # the ready line: the subscription is declared
            assert first.startswith("recording swarm/rec/**"), first
            proc = team.start_world(tmp_path / "run", duration=5.0, dt=0.1)
            _, logs = team.finish_world(proc, tmp_path / "run", timeout=240)
            rest, _ = rec.communicate(timeout=60)
            assert rec.returncode == 0, rest
            # Per key, what was left out and why: the world-sim's roster is not recorded.
            assert "swarm/rec/roster: " in rest, rest
            assert "(not a channel that recordings keep)" in rest, rest
            assert "invalid ones left out" not in rest
        finally:
            try:
                if rec is not None:
                    end_run(rec)
            finally:
                team.group.stop()
    T = len(logs[0]["t"])
    states = _by_k(out, "rec", "state", schema.decode_state)
    cmds = _by_k(out, "rec", "cmd", schema.decode_cmd)
    for i, g in enumerate(logs):
        assert sorted(states[i]) == list(range(T))
        assert sorted(cmds[i]) == list(range(T))
        for k in range(T):
            # The CSV logs keep 10 significant digits.
            assert states[i][k].q == pytest.approx((g["x"][k], g["y"][k], g["theta"][k]),
                                                   rel=1e-9, abs=1e-12)
            assert cmds[i][k].wheels == pytest.approx((g["vL"][k], g["vR"][k]),
                                                      rel=1e-9, abs=1e-12)
    ticks = [schema.decode_tick(p) for key, p, _ in iter_raw(out) if key == "swarm/rec/tick"]
    assert {t.k for t in ticks} == set(range(T))
    assert ticks[-1].final
    topics = {t for t, *_ in _read(out)}
    # The shape comes from the recorder's query at start; health reports (1 s period) may
    # not fall inside a lockstep run this short, so they are not required here.
    assert {"/robot/0/pose", "/robot/0/diag", "/team/scene", "/team/shape"} <= topics


@pytest.mark.zenoh
def test_replay_into_the_console_shows_the_runs_final_poses(run_dir, tmp_path):
    out = tmp_path / "run.mcap"
    export_run_dir(run_dir, out, team="orig")
    _, logs = read_run_dir(run_dir)
    with embedded_router() as router:
        console = ConsoleProcess(router.endpoint, "again")
        try:
            done = subprocess.run([SWARM, "replay", str(out), "--speed", "8", "--team", "again",
                                   "--connect", router.endpoint], capture_output=True,
                                  text=True, timeout=120, check=False)
            assert done.returncode == 0, done.stderr
            T = len(logs[0]["t"])

            def final():
                f = console.frame()
                return f if f["k"] == T - 1 and len(f["robots"]) == ROBOTS else None

            frame = wait_until(final, timeout=30, what="the console to show the last tick")
        finally:
            console.close()
    for r, g in zip(frame["robots"], logs, strict=True):
        # The console rounds poses to 1 mm / 1 mrad for the page.
        assert r["pose"] == pytest.approx([g["x"][-1], g["y"][-1], g["theta"][-1]], abs=6e-4)
        assert r["slot"] == pytest.approx([g["x_d"][-1], g["y_d"][-1], g["theta_d"][-1]],
                                          abs=6e-4)
    assert frame["final"]
    assert frame["shape"] is not None


@pytest.mark.zenoh
def test_replay_refuses_a_namespace_with_a_live_team(run_dir, tmp_path):
    out = tmp_path / "run.mcap"
    export_run_dir(run_dir, out, team="orig")
    with embedded_router() as router:
        token = router.session.liveliness().declare_token(keys.alive_key("busy", "agent", 0))
        try:
            done = subprocess.run([SWARM, "replay", str(out), "--team", "busy", "--connect",
                                   router.endpoint], capture_output=True, text=True,
                                  timeout=60, check=False)
        finally:
            token.undeclare()
    assert done.returncode == 1
    # Refused at the start, or (the start's 2 s liveliness query unanswered on a loaded
    # host: seen once at load 20) before the first message: nothing is published either way.
    refused_late = "team busy came up" in done.stderr and "stopped after 0 messages" in done.stderr
    assert "team busy is running" in done.stderr or refused_late, done.stderr


def test_replay_of_a_file_that_is_not_a_recording_is_a_clear_error(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    done = subprocess.run([SWARM, "replay", str(bad), "--connect", "tcp/127.0.0.1:9"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 1
    assert "swarm replay: error:" in done.stderr


