"""``swarm foxglove`` live: a WebSocket client subscribes and decodes against the schemas.

Real processes on a real router on loopback: ``swarm foxglove`` serves the team, and
``swarm replay`` publishes a recorded run into it. The client speaks Foxglove's WebSocket
protocol (``foxglove.sdk.v1``) with aiohttp, like Foxglove does: it reads the
advertised channels, subscribes to them, and decodes every message with the advertised
schema (JSON Schema, or protobuf from the advertised file descriptor set).
"""

import asyncio
import base64
import json
import struct
import subprocess
import time

import aiohttp
import pytest
from console_helpers import SWARM
from prockit import Served, stop_group

from swarm_agent.bus.session import embedded_router
from swarm_agent.core import ControllerParams, RobotParams, get_scenario
from swarm_agent.record import export_run_dir
from world_sim.engine import simulate
from world_sim.rundir import write_run_dir
from world_sim.summary import summarize

pytestmark = pytest.mark.zenoh

ROBOTS, DURATION, DT = 3, 6.0, 0.1
# (The shape is published once, before a client can subscribe to its new channel.)
WANT = {"/team/scene", "/team/poses", "/team/metrics", *(
    f"/robot/{i}/{ch}" for i in range(ROBOTS)
    for ch in ("pose", "slot", "wheels", "slot_error", "tasks", "gains", "diag"))}


def _proto_class(schema_name, b64):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def _client(url, start_replay, timeout_s):
    """Subscribe to every advertised channel; return {topic: [decoded messages]}."""
    import jsonschema

    channels, subs, got = {}, {}, {}
    async with aiohttp.ClientSession() as s, s.ws_connect(
            url, protocols=("foxglove.sdk.v1",), max_msg_size=0) as ws:
        assert ws.protocol == "foxglove.sdk.v1"
        start_replay()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if {t for t, m in got.items() if m} >= WANT:
                break
            try:
                msg = await ws.receive(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break  # the caller says what is missing
            if msg.type == aiohttp.WSMsgType.TEXT:
                body = json.loads(msg.data)
                if body["op"] == "serverInfo":
                    assert "clientPublish" not in body.get("capabilities", [])  # read-only
                if body["op"] != "advertise":
                    continue
                new = []
                for ch in body["channels"]:
                    if ch["encoding"] == "json":
                        assert ch["schemaEncoding"] == "jsonschema"
                        body_schema = json.loads(ch["schema"])
                        assert body_schema["properties"], ch["topic"]  # fields declared
                        validator = jsonschema.Draft202012Validator(body_schema)

                        def dec(data, validator=validator):
                            body = json.loads(data)
                            validator.validate(body)  # raises on a field that does not fit
                            return body
                    else:
                        assert (ch["encoding"], ch["schemaEncoding"]) == ("protobuf", "protobuf")
                        cls = _proto_class(ch["schemaName"], ch["schema"])
                        dec = cls.FromString
                    sub_id = len(subs) + 1
                    channels[ch["id"]] = ch
                    subs[sub_id] = (ch["topic"], dec)
                    new.append({"id": sub_id, "channelId": ch["id"]})
                await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif msg.type == aiohttp.WSMsgType.BINARY:
                data = msg.data
                if data[0] != 0x01:  # message data
                    continue
                sub_id, _log_time = struct.unpack_from("<IQ", data, 1)
                topic, dec = subs[sub_id]
                got.setdefault(topic, []).append(dec(data[13:]))
            else:
                raise AssertionError(f"WebSocket ended: {msg}")
    return got


def test_live_foxglove_serves_typed_channels_that_decode_against_their_schemas(tmp_path):
    sc, params, robot = get_scenario("E5"), ControllerParams(gains="fixed"), RobotParams()
    log = simulate(sc, robots=ROBOTS, duration=DURATION, dt=DT, seed=0, params=params,
                   robot=robot, rulebase=None)
    summary = summarize(log, scenario=sc, robots=ROBOTS, duration=DURATION, dt=DT, seed=0,
                        params=params, robot=robot)
    run = write_run_dir(tmp_path / "run", log, summary, figures=False, gif=False)
    mcap = tmp_path / "run.mcap"
    export_run_dir(run, mcap, team="orig")
    replay = []
    with embedded_router() as router, Served([SWARM, "foxglove", "--connect", router.endpoint, "--team", "live",
                 "--port", "0"], prefix="foxglove: ws://") as served:
        try:
            def start_replay():
                replay.append(subprocess.Popen(
                    [SWARM, "replay", str(mcap), "--team", "live", "--connect",
                     router.endpoint], stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL, start_new_session=True))

            got = asyncio.run(_client(served.url, start_replay, timeout_s=90))
        finally:
            for p in replay:
                stop_group(p, grace=60.0)
    assert set(got) >= WANT, sorted(WANT - set(got))
    scene = got["/team/scene"][-1]
    ids = {e.id: e for e in scene.entities}
    assert {e.frame_id for e in scene.entities} == {"world"}
    assert sorted(t.text for t in ids["robots"].texts) == [str(i) for i in range(ROBOTS)]
    assert len(ids["robots"].arrows) == ROBOTS  # headings
    assert len(ids["slots"].spheres) == ROBOTS
    assert len(ids["target_curve"].lines[0].points) > 100
    assert ids["trails"].lines
    w = got["/robot/1/wheels"][-1]
    assert w["limit"] == 2.2
    assert abs(w["v_l"]) <= 2.2
    assert abs(w["v_r"]) <= 2.2
    assert got["/robot/2/slot_error"][-1]["slot_error"] >= 0.0
    assert got["/team/metrics"][-1]["robots"] == ROBOTS
    assert set(got["/robot/0/gains"][-1]) >= {"lam2_x", "lam3_theta"}
    pose = got["/robot/0/pose"][-1]
    assert pose.frame_id == "world"
