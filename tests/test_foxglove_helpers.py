"""The Foxglove test client subscribes again when the server refuses a fresh channel.

foxglove-sdk advertises a channel before it enters it in the client's channel map, so a
subscription that arrives in between gets the status error "Unknown channel ID: N" and is
dropped (``tests/foxglove_helpers.py``). This server on loopback (aiohttp, the protocol's
own messages) refuses the first subscription to its channel that way and serves the
second: the client must end with the channel's message, having subscribed twice.
"""

import asyncio
import json
import struct

import pytest
from aiohttp import WSMsgType, web
from foxglove_helpers import RESUBSCRIBE, foxglove_client, recorded_mcap

SCHEMA = json.dumps({"type": "object", "properties": {"v": {"type": "number"}}})


async def _serve(refusals):
    subscribes = []

    async def handler(request):
        ws = web.WebSocketResponse(protocols=("foxglove.sdk.v1",))
        await ws.prepare(request)
        await ws.send_str(json.dumps({"op": "serverInfo", "name": "t", "capabilities": []}))
        await ws.send_str(json.dumps({"op": "advertise", "channels": [
            {"id": 7, "topic": "/x", "encoding": "json", "schemaName": "X",
             "schema": SCHEMA, "schemaEncoding": "jsonschema"}]}))
        async for msg in ws:
            if msg.type != WSMsgType.TEXT:
                continue
            body = json.loads(msg.data)
            if body["op"] != "subscribe":
                continue
            for sub in body["subscriptions"]:
                subscribes.append(sub)
                if len(subscribes) <= refusals:  # as the sdk does inside its race window
                    await ws.send_str(json.dumps({"op": "status", "level": 2,
                                                  "message": f"Unknown channel ID: {sub['channelId']}"}))
                    continue
                payload = json.dumps({"v": 1.5}).encode()
                await ws.send_bytes(struct.pack("<BIQ", 1, sub["id"], 0) + payload)
        return ws

    app = web.Application()
    app.router.add_get("/", handler)
    runner = web.AppRunner(app)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    port = site._server.sockets[0].getsockname()[1]
    return runner, f"ws://127.0.0.1:{port}", subscribes


def _run(refusals, timeout_s):
    async def main():
        runner, url, subscribes = await _serve(refusals)
        try:
            got = await foxglove_client(url, {"/x"}, lambda: None, timeout_s=timeout_s)
        finally:
            await runner.cleanup()
        return got, subscribes

    return asyncio.run(main())


def test_a_refused_subscription_is_repeated_and_served():
    got, subscribes = _run(refusals=1, timeout_s=20)
    assert got["/x"] == [{"v": 1.5}]
    assert [s["channelId"] for s in subscribes] == [7, 7]
    assert subscribes[0]["id"] != subscribes[1]["id"]  # a new subscription id


def test_the_client_gives_up_after_its_bounded_retries():
    got, subscribes = _run(refusals=RESUBSCRIBE + 1, timeout_s=3)
    assert "/x" not in got  # the caller then says what is missing
    assert len(subscribes) == RESUBSCRIBE + 1  # the first and RESUBSCRIBE repeats, no more


def test_the_live_servers_channels_made_up_front_are_those_its_messages_take(tmp_path):
    """``TeamChannels.channels`` (created before a client connects) matches what ``records`` logs.

    A recorded run's raw messages go through the live server's derivation; every record
    must land on a declared channel with the same schema and encoding, so that creating the
    channels up front changes nothing a client sees but the moment they are advertised.
    """
    pytest.importorskip("foxglove")
    from swarm_agent.record.foxglove import TeamChannels
    from swarm_agent.record.mcap_io import decode_key, iter_raw

    robots = 3
    mcap = recorded_mcap(tmp_path, robots=robots, duration=2.0, dt=0.1, team="t")
    derive = TeamChannels(raw=False)
    declared = {topic: (sd, enc) for topic, sd, enc in derive.channels(robots)}
    assert len(declared) == 5 + 8 * robots  # the team's five, each robot's eight
    seen = {}
    for key, payload, t_ns in iter_raw(mcap):
        channel, rid, msg = decode_key("t", key, payload)
        for rec in derive.records(key, channel, rid, msg, payload, t_ns):
            seen[rec.topic] = (rec.schema, rec.message_encoding)
    assert set(seen) >= {"/team/scene", "/team/metrics", "/robot/2/pose", "/robot/2/gains"}
    assert {t: declared.get(t) for t in seen} == seen


@pytest.mark.parametrize(("option", "values", "message"), [
    ("--robots", ("1", "10001"), "robots must be an integer in [2, 10000]"),
    ("--robot-channels", ("-1", "10001"), "robot channels must be an integer in [0, 10000]"),
])
def test_swarm_foxglove_refuses_a_bad_size_in_one_line(option, values, message):
    import subprocess

    pytest.importorskip("foxglove")
    from console_helpers import SWARM

    for bad in values:
        r = subprocess.run([SWARM, "foxglove", option, bad, "--port", "0"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        assert message in r.stderr
        assert "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
