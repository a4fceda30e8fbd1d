"""A stolen robot certificate that fills the public router's sessions does not deny the stop.

zenoh 1.10 keeps one session table per router, shared by all its listeners, and its access
control acts only after a session is up: a client with one valid robot certificate opens
sessions until the router refuses every new one, on every listener. The secure profile's
operator's router is a process of its own (its own table, its own listener), linked to the
public one before anyone can reach either (``swarm_agent.deploy.router.secure_router_pair``).
Real certificates, real router processes, real sessions; the attacker is a process of its own.
"""

import subprocess
import sys
import time
from pathlib import Path

import floodkit
import pytest
import zenoh
from floodkit import HandshakeFlood, SessionFill
from prockit import wait_until

from swarm_agent.bus import keys, schema
from swarm_agent.bus.security import TlsFiles, secure_client_config, secure_router, tls_env
from swarm_agent.deploy.certs import make_team_certs
from swarm_agent.deploy.router import secure_router_pair

pytestmark = pytest.mark.zenoh

TEAM = "sl"
SWARM = str(Path(sys.executable).parent / "swarm")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_team_certs(d, team=TEAM, robots=3)
    return d


def _files(certs, role):
    return TlsFiles.in_dir(certs, f"{role}.{TEAM}")


def _opens(endpoint, certs, role, timeout_ms=3000):
    """Whether a new session with ``role``'s certificate opens on ``endpoint``."""
    return floodkit.opens(endpoint, _files(certs, role), timeout_ms)


def Stops(endpoint, certs):
    """A robot's subscription to the team's stop (robot-0's certificate)."""
    return floodkit.Stops(endpoint, TEAM, _files(certs, "robot-0"))


def _swarm_stop(endpoint, certs, reason):
    env = {**__import__("os").environ, **tls_env(_files(certs, "operator"))}
    return subprocess.run([SWARM, "stop", "--connect", endpoint, "--team", TEAM,
                           "--wait-s", "0", "--reason", reason],
                          capture_output=True, text=True, timeout=120, env=env)


def test_one_router_with_two_listeners_is_denied_by_one_full_table(certs):
    """The control: in one router, a full table shuts the operator listener too."""
    with secure_router(_files(certs, "router"), team=TEAM, robots=3) as router, \
            SessionFill(router.endpoint, certs, f"robot-1.{TEAM}") as fill:
        assert fill.count >= 100, fill.count  # about 351 with zenoh 1.10's defaults
        assert not _opens(router.endpoint, certs, "operator")
        assert not _opens(router.local_endpoint, certs, "operator")  # the old design's hole


def test_a_full_public_router_leaves_the_operators_stop_working(certs, tmp_path):
    with secure_router_pair(certs, team=TEAM, robots=3, log_dir=tmp_path) as pair:
        robot = Stops(pair.endpoint, certs)  # a robot on the network: the public router
        try:
            with SessionFill(pair.endpoint, certs, f"robot-1.{TEAM}") as fill:
                assert fill.count >= 100, fill.count
                # The attack works on the public router: no new session there.
                assert not _opens(pair.endpoint, certs, "operator")
                # The operator's router is untouched: a new session opens, and swarm stop
                # (a real process) reaches the robot through the link to the public router.
                assert _opens(pair.local_endpoint, certs, "operator")
                done = _swarm_stop(pair.local_endpoint, certs, "slot test")
                assert done.returncode == 0, done.stderr
                _, msg = robot.wait(1, timeout=10)
                assert msg.engaged
                assert msg.reason == "slot test"
                # In process: from the new session to the robot's delivery, under 1 s.
                with zenoh.open(secure_client_config(pair.local_endpoint,
                                                     _files(certs, "operator"))) as op:
                    t0 = time.monotonic()
                    op.put(keys.stop_key(TEAM), schema.encode_stop(
                        schema.StopMsg(True, time.time(), "test", "timed")))
                    t_recv, msg = robot.wait(2, timeout=10)
                assert msg.reason == "timed"
                assert t_recv - t0 < 1.0, t_recv - t0
            # The public router admits sessions again once the attacker is gone.
            wait_until(lambda: _opens(pair.endpoint, certs, "operator"), timeout=30,
                       what="the public router to admit a session again", poll=0.5)
        finally:
            robot.close()


def test_a_handshake_flood_on_the_public_router_leaves_the_operators_router_open(certs,
                                                                                  tmp_path):
    with secure_router_pair(certs, team=TEAM, robots=3, log_dir=tmp_path) as pair:
        robot = Stops(pair.endpoint, certs)
        host, port = pair.endpoint.removeprefix("tls/").rsplit(":", 1)
        try:
            with HandshakeFlood(host, int(port), rate=40.0) as flood:
                time.sleep(2.0)  # the flood's backlog builds up first
                assert not _opens(pair.endpoint, certs, "operator")  # control: shut
                t0 = time.monotonic()
                with zenoh.open(secure_client_config(pair.local_endpoint,
                                                     _files(certs, "operator"))) as op:
                    op.put(keys.stop_key(TEAM), schema.encode_stop(
                        schema.StopMsg(True, time.time(), "test", "flood")))
                    t_recv, msg = robot.wait(1, timeout=10)
                assert flood.refused > 0
            assert msg.reason == "flood"
            assert t_recv - t0 < 1.0, t_recv - t0  # a new session and a put, under 1 s
        finally:
            robot.close()


def test_a_secured_run_ends_with_a_reason_when_its_public_router_dies(certs, tmp_path):
    """The public router is a child process: its death ends the run like any child's."""
    import os
    import signal

    from floodkit import environment, start_secure_run, wait_team
    from prockit import end_run, processes_of

    run, _, local = start_secure_run(certs, TEAM, 3, duration=600.0, out=tmp_path / "run",
                                     logs=tmp_path / "logs", stderr=subprocess.PIPE)
    try:
        with environment(tls_env(_files(certs, "operator"))):
            wait_team(f"tls/127.0.0.1:{local}", TEAM, 3, timeout=300.0,
                      alive=lambda: run.poll() is None)
        pid = next(p for p, argv in processes_of(run.pid) if b"swarm_agent.router_cmd" in argv)
        os.kill(pid, signal.SIGKILL)
        assert run.wait(timeout=120) == 1
        err = run.stderr.read().decode()
    finally:
        end_run(run, grace=30.0)
    assert "the public router exited with code -9" in err, err
    assert "router ready on" in (tmp_path / "logs" / "router.log").read_text()
