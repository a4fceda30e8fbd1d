"""Helpers of the Foxglove tests: a WebSocket client of Foxglove's protocol (foxglove.sdk.v1)."""

import base64
import json
import re
import struct
import time

import aiohttp

#: Subscriptions of one channel that the client repeats after the server refused them.
RESUBSCRIBE = 5


def recorded_mcap(tmp_path, *, robots, duration, dt, team):
    """An in-process E5 run (fixed gains), its run directory and its MCAP export: the path."""
    from swarm_agent.core import ControllerParams, RobotParams, get_scenario
    from swarm_agent.record import export_run_dir
    from world_sim.engine import simulate
    from world_sim.rundir import write_run_dir
    from world_sim.summary import summarize

    sc, params, robot = get_scenario("E5"), ControllerParams(gains="fixed"), RobotParams()
    log = simulate(sc, robots=robots, duration=duration, dt=dt, seed=0, params=params,
                   robot=robot, rulebase=None)
    summary = summarize(log, scenario=sc, robots=robots, duration=duration, dt=dt, seed=0,
                        params=params, robot=robot)
    run = write_run_dir(tmp_path / "run", log, summary, figures=False, gif=False)
    mcap = tmp_path / "run.mcap"
    export_run_dir(run, mcap, team=team)
    return mcap


def _proto_class(schema_name, b64):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def foxglove_client(url, want, start, timeout_s, done=None, advertised=None):
    """Subscribe to every advertised channel until ``want`` topics have messages.

    ``start()`` is called once the WebSocket is open; ``done(got)``, if given, must also
    hold before the client stops (a condition on what arrived, e.g. a scene with trails).
    ``advertised``, if given, is a set that receives every topic the server advertised.
    Returns {topic: [decoded messages]}.

    foxglove-sdk (0.30, and its main branch) sends a channel's advertisement before it
    enters the channel in the client's map (``ConnectedClient::advertise_channels``), so a
    subscription that arrives in between is refused with the status error "Unknown channel
    ID: N" and never served. The client then subscribes again, as a robust Foxglove client
    must, at most :data:`RESUBSCRIBE` times per channel (each retry answers the server's
    error message: no timer).
    """
    import jsonschema

    channels, subs, got, decoders, retried = {}, {}, {}, {}, {}
    statuses = []  # the server's status messages: it sends one before closing a backlogged client
    async with aiohttp.ClientSession() as s, s.ws_connect(
            url, protocols=("foxglove.sdk.v1",), max_msg_size=0) as ws:
        assert ws.protocol == "foxglove.sdk.v1"
        start()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if {t for t, m in got.items() if m} >= want and (done is None or done(got)):
                break
            try:
                msg = await ws.receive(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break  # the caller says what is missing
            if msg.type == aiohttp.WSMsgType.TEXT:
                body = json.loads(msg.data)
                if body["op"] == "serverInfo":
                    assert "clientPublish" not in body.get("capabilities", [])  # read-only
                if body["op"] == "status":
                    statuses.append((body.get("level"), body.get("message")))
                    refused = re.fullmatch(r"Unknown channel ID: (\d+)", str(body.get("message")))
                    cid = int(refused[1]) if refused else None
                    if cid in decoders and retried.get(cid, 0) < RESUBSCRIBE:
                        retried[cid] = retried.get(cid, 0) + 1
                        sub_id = len(subs) + 1
                        subs[sub_id] = decoders[cid]
                        await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": sub_id, "channelId": cid}]}))
                if body["op"] != "advertise":
                    continue
                new = []
                for ch in body["channels"]:
                    if advertised is not None:
                        advertised.add(ch["topic"])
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
                    subs[sub_id] = decoders[ch["id"]] = (ch["topic"], dec)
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
                seen = sorted(t for t, m in got.items() if m)
                raise AssertionError(f"WebSocket ended: {msg}; topics with messages: {seen}; "
                                     f"server status messages: {statuses or 'none'}")
    return got
