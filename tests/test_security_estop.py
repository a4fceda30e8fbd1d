"""The e-stop always gets through: a secured real-time team under the two attacks on its router.

A `swarm run --secure --console` team of 3 real-time agents (real processes, real
certificates). Two attacks on the public port, one at a time: a stolen robot certificate
that fills the public router's session table (tests/floodkit.py ``SessionFill``), and 40
failed TLS handshakes a second (``HandshakeFlood``). Under each, ``swarm stop`` (a real
process, through the operator's router) and the console's E-STOP (its WebSocket, with the
run's token and Origin) are acknowledged by every agent within 1 s of the stop reaching the
bus, and released the same way.

``remote``: the operator's router listens on 127.0.0.2 (``--operator-host``), a second
address standing in for the router's host seen from an operator's machine, and ``swarm
stop`` (a process apart from the launcher) dials that address. ``operator-port-fill``: the
attacker's robot certificate reaches the operator's port too (a remote operator's router
that is not firewalled) and fills the operator's router's table: a new ``swarm stop``
session is refused there, while the console's E-STOP, on the session it opened at its
start, is acknowledged by every agent within 1 s.
"""

import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import pytest
from floodkit import AckWatch, HandshakeFlood, SessionFill, environment, wait_team
from prockit import end_run

from swarm_agent.bus.security import TlsFiles, tls_env
from swarm_agent.bus.session import free_tcp_port
from swarm_agent.deploy.certs import make_team_certs

pytestmark = [pytest.mark.zenoh, pytest.mark.slow]

TEAM = "es"
ROBOTS = 3
TOKEN = "estop-test-token-0123456789abcdef"
SWARM = str(Path(sys.executable).parent / "swarm")


async def _console(port, op):
    base = f"127.0.0.1:{port}"
    async with aiohttp.ClientSession() as s, s.ws_connect(
            f"ws://{base}/ws?token={TOKEN}", origin=f"http://{base}") as ws:
        await ws.send_str(json.dumps({"op": op}))
        async for m in ws:
            msg = json.loads(m.data)
            if msg.get("type") == "reply":
                return msg
    raise AssertionError("the console closed without a reply")


REMOTE = "127.0.0.2"  # a second loopback address: the router's host as a remote operator dials it


def _swarm_stop(operator, env, release=False):
    return subprocess.run([SWARM, "stop", "--connect", operator, "--team", TEAM, "--robots",
                           str(ROBOTS), "--wait-s", "20", *(["--release"] if release else [])],
                          capture_output=True, text=True, timeout=120, env=env)


def _check(acks, engaged, since):
    first = acks.latency(engaged, since)
    assert sorted(first) == list(range(ROBOTS)), first
    assert max(first.values()) < 1.0, first
    return max(first.values())


@pytest.mark.parametrize(("attack", "via"), [
    ("session-fill", "local"), ("handshake-flood", "local"),
    ("session-fill", "remote"), ("handshake-flood", "remote"),
    ("operator-port-fill", "remote")])
def test_swarm_stop_and_the_console_get_through_an_attack_on_the_public_port(tmp_path,
                                                                              attack, via):
    certs = tmp_path / "certs"
    from swarm_agent.deploy.certs import DEFAULT_ROUTER_HOSTS

    make_team_certs(certs, team=TEAM, robots=ROBOTS,
                    router_hosts=(*DEFAULT_ROUTER_HOSTS, REMOTE))
    public, local, console = free_tcp_port(), free_tcp_port(), free_tcp_port()
    op_host = REMOTE if via == "remote" else "127.0.0.1"
    run = subprocess.Popen(
        [SWARM, "run", "S2", "--robots", str(ROBOTS), "--mode", "realtime", "--duration", "600",
         "--no-figures", "--quiet", "--team", TEAM, "--cert-dir", str(certs),
         "--router-port", str(public), "--operator-port", str(local),
         "--operator-host", op_host, "--console",
         "--console-port", str(console), "--out", str(tmp_path / "run")],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True, env={**os.environ, "SWARM_CONSOLE_TOKEN": TOKEN})
    operator = f"tls/{op_host}:{local}"
    files = TlsFiles.in_dir(certs, f"operator.{TEAM}")
    env = {**os.environ, **tls_env(files)}
    acks = None
    try:
        with environment(tls_env(files)):
            wait_team(operator, TEAM, ROBOTS, timeout=300.0, alive=lambda: run.poll() is None)
        acks = AckWatch(operator, TEAM, files)
        if attack == "session-fill":
            cm = SessionFill(f"tls/127.0.0.1:{public}", certs, f"robot-1.{TEAM}")
        elif attack == "operator-port-fill":
            cm = SessionFill(operator, certs, f"robot-1.{TEAM}")
        else:
            cm = HandshakeFlood("127.0.0.1", public, rate=40.0)
        with cm as a:
            if attack.endswith("fill"):
                assert a.count >= 100, a.count
            else:
                time.sleep(2.0)
            worst = []
            if attack == "operator-port-fill":
                # The hole this attack opens: no new session on the operator's router.
                done = _swarm_stop(operator, env)
                assert done.returncode != 0, done.stdout + done.stderr
                assert "cannot reach" in done.stdout + done.stderr, done.stdout + done.stderr
            else:
                since = time.monotonic()
                done = _swarm_stop(operator, env)
                assert done.returncode == 0, done.stdout + done.stderr
                assert f"{ROBOTS} agent(s) acknowledged" in done.stdout, done.stdout
                worst.append(_check(acks, True, since))
                since = time.monotonic()
                done = _swarm_stop(operator, env, release=True)
                assert done.returncode == 0, done.stdout + done.stderr
                worst.append(_check(acks, False, since))
            for op, engaged in (("estop", True), ("release", False)):
                since = time.monotonic()
                reply = asyncio.run(_console(console, op))
                assert reply["ok"], reply
                assert f"{ROBOTS} of {ROBOTS} agents acknowledged" in reply["message"], reply
                worst.append(_check(acks, engaged, since))
            if attack == "handshake-flood":
                assert a.refused > 0
        print(f"{attack} via {via}: slowest acknowledgement of each stop {worst} s")
    finally:
        if acks is not None:
            acks.close()
        end_run(run, grace=60.0)
