"""Who may use the console: token, Origin, Host, loopback, and identity from the key.

Real console processes on a real router on loopback; the hostile page runs in a real
headless Chromium, served from another origin (another port of 127.0.0.1).
"""

import asyncio
import contextlib
import os
import subprocess
import threading
import urllib.error
import urllib.request
from pathlib import Path

import aiohttp
import pytest
from console_helpers import CHROMIUM, CHROMIUM_ARGS, SWARM, ConsoleProcess
from prockit import wait_until

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import embedded_router, free_tcp_port

pytestmark = pytest.mark.zenoh


def _status(url, headers=None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


async def _ws_status(url, origin):
    """HTTP status of a WebSocket upgrade (101 when it opened)."""
    async with aiohttp.ClientSession() as s:
        try:
            async with s.ws_connect(url, origin=origin) as ws:
                await ws.receive(timeout=30)  # the first frame
                return 101
        except aiohttp.WSServerHandshakeError as exc:
            return exc.status


def test_token_origin_and_host_are_required_and_refusals_are_logged():
    with embedded_router() as router:
        console = ConsoleProcess(router.endpoint, "acl")
        try:
            base, tok, origin = console.base, console.token, console.origin
            assert len(tok) >= 16
            assert console.url == f"{base}?token={tok}"
            assert base.startswith("http://127.0.0.1:")  # loopback by default
            ws = base.replace("http://", "ws://") + "ws"
            run = asyncio.run
            assert run(_ws_status(f"{ws}?token={tok}", origin)) == 101  # the operator's page
            assert run(_ws_status(ws, origin)) == 403  # no token
            wrong = tok[:-1] + ("y" if tok.endswith("x") else "x")  # never the token itself
            assert wrong != tok
            assert run(_ws_status(f"{ws}?token={wrong}", origin)) == 403  # a wrong one
            assert run(_ws_status(f"{ws}?token={tok}", None)) == 403  # no Origin
            assert run(_ws_status(f"{ws}?token={tok}", "http://evil.example")) == 403
            other = origin.rsplit(":", 1)[0] + f":{free_tcp_port()}"
            assert run(_ws_status(f"{ws}?token={tok}", other)) == 403  # same host, other port
            # The shell of the page is public (no data in it); the API wants the token.
            assert _status(base) == 200
            assert _status(base + "static/app.js") == 200
            assert _status(base + "api/frame") == 403
            assert _status(base + "api/stats") == 403
            assert _status(f"{base}api/frame?token={tok}") == 200
            # DNS rebinding: a name that resolves to us, but is not ours.
            assert _status(f"{base}api/frame?token={tok}", {"Host": "evil.example"}) == 403
            assert _status(base, {"Host": "evil.example"}) == 403
            assert console.stats()["denied"] == 9
        finally:
            console.close()
    log = "".join(console.output)
    assert "403 GET /ws" in log
    assert "no valid token" in log
    assert "Origin" in log


def test_a_non_loopback_console_needs_https():
    r = subprocess.run([SWARM, "console", "--host", "0.0.0.0", "--port", "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "HTTPS only: give --tls-cert and --tls-key" in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_https_console_with_the_operators_certificate(tmp_path):
    import ssl

    from swarm_agent.deploy.certs import common_name, make_ca, make_leaf

    certs = tmp_path / "certs"
    ca, _ = make_ca(certs)
    files = make_leaf(certs, common_name("operator", "tls"), hosts=["127.0.0.1"])
    with embedded_router() as router:
        console = ConsoleProcess(router.endpoint, "tls", "--tls-cert", str(files.cert),
                                 "--tls-key", str(files.key))
        try:
            assert console.url.startswith("https://127.0.0.1:")
            ctx = ssl.create_default_context(cafile=str(ca))  # verifies name and chain
            url = f"{console.base}api/frame?token={console.token}"
            with urllib.request.urlopen(url, timeout=10, context=ctx) as r:
                assert r.status == 200
            with pytest.raises(ConnectionResetError):  # no plain HTTP: the link is closed
                urllib.request.urlopen(url.replace("https://", "http://"), timeout=10)
        finally:
            console.close()


def test_a_body_naming_another_robot_is_dropped_and_counted_per_key():
    # Robot 1's own key carries commands that name robot 2, and a robot 777 that does not
    # exist: the console shows neither forged wheels nor a phantom robot.
    with embedded_router() as router:
        console = ConsoleProcess(router.endpoint, "idk")
        try:
            s = router.session
            key1 = keys.robot_key("idk", 1, "cmd")
            s.put(keys.robot_key("idk", 2, "state"), schema.encode_state(
                schema.StateMsg(2, 0, 0.0, 0.0, (1.0, 2.0, 0.0), (0.0, 0.0), 0.0)))
            s.put(keys.robot_key("idk", 2, "cmd"),
                  schema.encode_cmd(schema.CmdMsg(2, 0, 0.0, 0.0, (0.1, 0.1), 0, None)))
            for forged in (2, 777):
                s.put(key1, schema.encode_cmd(schema.CmdMsg(forged, 1, 0.1, 0.0, (1.5, -1.5),
                                                            0, None)))
            s.put(keys.robot_key("idk", 1, "diag"), schema.encode_health(schema.HealthMsg(
                2, "agent", 0.0, "z", "lockstep", {}, {"estop": 1}, {})))
            f = wait_until(lambda: (g := console.frame())["forged"] and sum(
                g["forged"].values()) == 3 and g, timeout=30, what="three forged messages")
            assert f["forged"] == {key1: 2, keys.robot_key("idk", 1, "diag"): 1}
            assert [r["id"] for r in f["robots"]] == [2]  # no robot 1 (no own data), no 777
            assert f["robots"][0]["wheels"] == [0.1, 0.1]  # not the forged 1.5, -1.5
            assert f["robots"][0]["estop"] is None
            assert f["drops"] == 3
        finally:
            console.close()


_HOSTILE = """<!doctype html><title>not the console</title><script>
window.result = null;
const ws = new WebSocket(%r);
ws.onopen = () => {
  ws.send(JSON.stringify({op: "estop"})); ws.send(JSON.stringify({op: "release"}));
  ws.send(JSON.stringify({op: "shape", a: 3}));
  window.result = "open";
};
ws.onclose = (ev) => { if (window.result === null) window.result = "refused " + ev.code; };
</script>"""


@pytest.mark.skipif(not Path(CHROMIUM).exists() and os.environ.get("CI") != "true",
                    reason=f"{CHROMIUM} is not installed (apt-get install chromium)")
def test_in_chromium_another_origin_cannot_steer_but_the_operators_page_can(tmp_path):
    from aiohttp import web
    from playwright.sync_api import sync_playwright

    stops: list[schema.StopMsg] = []
    got_stop = threading.Event()

    def on_stop(sample):
        stops.append(schema.decode_stop(sample.payload.to_bytes()))
        got_stop.set()

    evil_port = free_tcp_port()
    app = web.Application()
    loop = asyncio.new_event_loop()
    runner = web.AppRunner(app)
    serving = threading.Thread(target=loop.run_forever, daemon=True)
    # Every resource is released in reverse order, whatever step fails (the console process
    # first of all: a console leaked here once, when a step before the old `try` raised).
    with contextlib.ExitStack() as stack:
        stack.callback(loop.close)
        router = stack.enter_context(embedded_router())
        sub = router.session.declare_subscriber(keys.stop_key("web2"), on_stop)
        stack.callback(sub.undeclare)
        console = stack.enter_context(ConsoleProcess(router.endpoint, "web2"))
        # The hostile page, on another port of 127.0.0.1, even knows the token.
        ws_url = console.base.replace("http://", "ws://") + f"ws?token={console.token}"

        async def hostile(_request):
            return web.Response(text=_HOSTILE % ws_url, content_type="text/html")

        app.router.add_get("/", hostile)
        loop.run_until_complete(runner.setup())
        stack.callback(lambda: loop.run_until_complete(runner.cleanup()))
        loop.run_until_complete(web.TCPSite(runner, "127.0.0.1", evil_port).start())
        serving.start()
        stack.callback(serving.join, timeout=10)
        stack.callback(loop.call_soon_threadsafe, loop.stop)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS,
                                         headless=True)
            try:
                evil = browser.new_page()
                evil.goto(f"http://127.0.0.1:{evil_port}/")
                evil.wait_for_function("window.result !== null", timeout=30e3)
                assert evil.evaluate("window.result").startswith("refused")
                wait_until(lambda: console.stats()["denied"] >= 1, timeout=10,
                           what="the refusal counted")
                # The operator's page, opened from the printed URL, can.
                page = browser.new_page()
                page.goto(console.url)
                page.wait_for_function("window.consoleFrames > 0", timeout=30e3)
                assert "token" not in page.url  # taken out of the address bar
                page.click("#estop")
                page.wait_for_function("window.consoleReplies.length > 0", timeout=60e3)
                reply = page.evaluate("window.consoleReplies[0]")
                assert reply["op"] == "estop", reply
                assert reply["ok"], reply
                assert got_stop.wait(30)
                # The first stop on the bus is the operator's: the hostile page sent none.
                assert stops[0].engaged
                assert stops[0].reason == "console e-stop"
                page.reload()  # the token survives a reload (sessionStorage)
                page.wait_for_function("window.consoleFrames > 0", timeout=30e3)
            finally:
                browser.close()
    assert f"Origin 'http://127.0.0.1:{evil_port}'" in "".join(console.output)
