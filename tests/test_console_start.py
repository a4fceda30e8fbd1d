"""The console's Start button: least privilege for what it starts, and never on a live team.

Issue 30: the agents the console started inherited the console's token and, under
--secure, the operator's certificate (with which they could not drive); on a live team
started elsewhere the Start button was enabled and its team size said 5. Real processes,
a real router; the secured case with real certificates.
"""

import json
import os
from pathlib import Path

import aiohttp
import pytest
from console_helpers import CHROMIUM, CHROMIUM_ARGS, ConsoleProcess
from prockit import wait_until

from swarm_agent.bus import keys
from swarm_agent.bus.security import TlsFiles, secure_router, tls_env
from swarm_agent.bus.session import LivelinessWatch, embedded_router
from swarm_agent.console.runner import TeamRunner
from swarm_agent.deploy.certs import make_team_certs

pytestmark = pytest.mark.zenoh

TOKEN = "console-secret-token-0123456789"


def test_the_team_a_console_starts_gets_none_of_its_secrets(monkeypatch):
    monkeypatch.setenv("SWARM_CONSOLE_TOKEN", TOKEN)
    monkeypatch.setenv("SWARM_FOXGLOVE_TOKEN", TOKEN + "-fox")
    with embedded_router() as router, LivelinessWatch(
            router.session, keys.alive_wildcard("cs")) as watch:
        runner = TeamRunner(router.endpoint, "cs", watch)
        try:
            runner.start("S2", 2, duration_s=60.0)
            children = runner._group.children
            assert {"shape-server", "agent-00", "agent-01", "world-sim"} <= set(children)
            for name, proc in children.items():
                env = Path(f"/proc/{proc.pid}/environ").read_bytes().split(b"\0")
                assert not any(TOKEN.encode() in v for v in env), name
        finally:
            runner.close()


async def _start(console):
    async with aiohttp.ClientSession() as s, s.ws_connect(
            f"{console.base}ws?token={console.token}", origin=console.origin) as ws:
        await ws.send_str(json.dumps({"op": "start", "robots": 2}))
        async for m in ws:
            msg = json.loads(m.data)
            if msg.get("type") == "reply":
                return msg
    raise AssertionError("no reply")


def test_under_the_secure_profile_the_console_refuses_to_start_a_team(tmp_path, monkeypatch):
    import asyncio

    make_team_certs(tmp_path, team="cz", robots=2)
    with secure_router(TlsFiles.in_dir(tmp_path, "router.cz"), team="cz", robots=2) as router:
        for k, v in tls_env(TlsFiles.in_dir(tmp_path, "operator.cz")).items():
            monkeypatch.setenv(k, v)  # the console's process: the operator's certificate
        console = ConsoleProcess(router.local_endpoint, "cz")
        try:
            f = wait_until(console.frame, timeout=30, what="a frame")
            assert f["console"]["can_start"] is False
            assert "only the operator's certificate" in f["console"]["start_refused"]
            reply = asyncio.run(_start(console))
        finally:
            console.close()
    assert reply["ok"] is False
    assert "swarm run --secure" in reply["message"]


@pytest.mark.skipif(not Path(CHROMIUM).exists() and os.environ.get("CI") != "true",
                    reason=f"{CHROMIUM} is not installed (apt-get install chromium)")
def test_on_a_live_team_start_is_off_and_the_size_is_the_teams(tmp_path):
    """A team that someone else runs (6 agents' tokens), in Chromium: Start off, size 6."""
    from playwright.sync_api import sync_playwright

    with embedded_router() as router:
        tokens = [router.session.liveliness().declare_token(keys.alive_key("cl", "agent", i))
                  for i in range(6)]
        console = ConsoleProcess(router.endpoint, "cl", "--robots", "5")
        try:
            f = wait_until(lambda: (g := console.frame())["processes"]["agents"] == 6 and g,
                           timeout=30, what="the console to see 6 agents")
            with sync_playwright() as pw:
                ctx = pw.chromium.launch_persistent_context(
                    str(tmp_path / "profile"), executable_path=CHROMIUM, args=CHROMIUM_ARGS,
                    headless=True)
                try:
                    page = ctx.new_page()
                    page.goto(console.url)
                    page.wait_for_function("window.consoleDrawn > 1", timeout=30e3)
                    disabled = page.evaluate("document.getElementById('start').disabled")
                    size = page.evaluate("document.getElementById('start-robots').value")
                finally:
                    ctx.close()
        finally:
            console.close()
            for t in tokens:
                t.undeclare()
    assert f["console"]["team_live"] is True
    assert f["console"]["can_start"] is False
    assert f["console"]["owns_team"] is False
    assert disabled is True
    assert size == "6"
