"""The live Foxglove server keeps the console's rules: its token, no foreign Origin, its Host.

A real ``swarm foxglove`` process on a real router (loopback). The attack of issue 30 was a
client claiming ``Origin: http://evil.example`` with no token, answered ``101`` with the
team's channels; now it, a wrong token, another Host and a foreign Origin with the right
token each get 403 (and a log line), while the URL the server printed (with its token)
opens, as does a page from an Origin given with ``--allow-origin``.
"""

import asyncio
import contextlib
import json

import aiohttp
import pytest
from console_helpers import SWARM
from prockit import Served, wait_until

from swarm_agent.bus.session import embedded_router

pytestmark = pytest.mark.zenoh

APP = "https://app.foxglove.dev"


async def _upgrade(url, *, origin=None, host=None):
    """The upgrade's status (101 with the server's first op, or the refusal's status)."""
    headers = {} if host is None else {"Host": host}
    async with aiohttp.ClientSession() as s:
        try:
            async with s.ws_connect(url, protocols=("foxglove.sdk.v1",), origin=origin,
                                    headers=headers) as ws:
                first = json.loads((await ws.receive(timeout=10)).data)
                return 101, first["op"], ws.protocol
        except aiohttp.WSServerHandshakeError as exc:
            return exc.status, None, None


def test_the_foxglove_server_refuses_an_upgrade_without_its_token_or_from_a_foreign_origin():
    pytest.importorskip("foxglove")
    with embedded_router() as router, Served(
            [SWARM, "foxglove", "--connect", router.endpoint, "--team", "acc", "--port", "0",
             "--robots", "3", "--allow-origin", APP], prefix="foxglove: ws://") as served:
        url = served.url
        base, _, query = url.partition("?")
        assert query.startswith("token=")
        port = base.rstrip("/").rsplit(":", 1)[1]
        cases = {
            "the printed URL": _upgrade(url),
            "the allowed web app": _upgrade(url, origin=APP),
            "no token, a foreign page": _upgrade(base, origin="http://evil.example"),
            "no token": _upgrade(base),
            "a wrong token": _upgrade(f"{base}?token=not-the-token-0123456789"),
            "the token from a foreign page": _upgrade(url, origin="http://evil.example"),
            "the token from a page on loopback": _upgrade(url, origin=f"http://127.0.0.1:{port}"),
            "another Host (DNS rebinding)": _upgrade(url, host=f"evil.example:{port}"),
        }

        async def run_all():
            return {k: await v for k, v in cases.items()}

        got = asyncio.run(run_all())
        # a refusal's log line may reach the pipe after its 403 reaches the client
        kinds = ("token", "origin", "host")
        with contextlib.suppress(TimeoutError):  # the asserts below say which one is missing
            wait_until(lambda: all(f"foxglove request ({k})" in "".join(served.output)
                                   for k in kinds),
                       timeout=10.0, what="the server's log line of each kind of refusal")
        output = "".join(served.output)
    assert got["the printed URL"] == (101, "serverInfo", "foxglove.sdk.v1")
    assert got["the allowed web app"][0] == 101
    for what in ("no token, a foreign page", "no token", "a wrong token",
                 "the token from a foreign page", "the token from a page on loopback",
                 "another Host (DNS rebinding)"):
        assert got[what] == (403, None, None), (what, got[what])
    for k in kinds:
        assert f"foxglove request ({k})" in output
