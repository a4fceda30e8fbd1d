"""A TLS handshake flood on the public port does not hold up the emergency stop.

Clients without a certificate flood the router's public TLS listener (tests/floodkit.py);
zenoh 1.10 then admits no new session there for as long as the flood lasts and tens of
seconds after. The operator's stop goes through the router's operator listener (loopback,
its own port, the same certificates and access control) and reaches the robots at once.
Real certificates, a real router, real sessions and, in the slow test, a real team.
"""

import threading
import time

import pytest
import zenoh
from floodkit import HandshakeFlood, environment, start_secure_run, timed_stop, wait_team
from prockit import end_run

from swarm_agent.bus import keys, schema
from swarm_agent.bus.client import send_stop
from swarm_agent.bus.security import TlsFiles, secure_client_config, secure_router, tls_env
from swarm_agent.deploy.certs import make_team_certs

pytestmark = pytest.mark.zenoh

TEAM = "fl"
RATE = 40.0  # failed handshakes per second, as in issue 13's report
WAIT_S = 60.0


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_team_certs(d, team=TEAM, robots=3)
    return d


def _hostport(endpoint):
    host, port = endpoint.removeprefix("tls/").rsplit(":", 1)
    return host, int(port)


def test_stop_reaches_a_robot_through_the_operator_listener_during_a_flood(certs, monkeypatch):
    got, cond = [], threading.Condition()

    def on_stop(sample):
        with cond:
            got.append(schema.decode_stop(sample.payload.to_bytes()))
            cond.notify_all()

    with secure_router(TlsFiles.in_dir(certs, f"router.{TEAM}"), team=TEAM, robots=3) as router:
        assert router.local_endpoint is not None
        assert router.local_endpoint.startswith("tls/127.0.0.1:")
        robot = zenoh.open(secure_client_config(router.endpoint,
                                                TlsFiles.in_dir(certs, f"robot-0.{TEAM}")))
        try:
            sub = robot.declare_subscriber(keys.stop_key(TEAM), on_stop)
            with HandshakeFlood(*_hostport(router.endpoint), rate=RATE) as flood:
                # Control: the flood does shut the public port to new sessions.
                late = secure_client_config(router.endpoint,
                                            TlsFiles.in_dir(certs, f"operator.{TEAM}"))
                late.insert_json5("transport/unicast/open_timeout", "3000")
                t0 = time.monotonic()
                with pytest.raises(zenoh.ZError):
                    zenoh.open(late).close()
                assert time.monotonic() - t0 >= 2.5  # it waited for the listener, in vain
                # The stop through the operator listener: a new session, a put, delivered.
                for k, v in tls_env(TlsFiles.in_dir(certs, f"operator.{TEAM}")).items():
                    monkeypatch.setenv(k, v)
                t0 = time.monotonic()
                send_stop(router.local_endpoint, TEAM, reason="flood test")
                with cond:
                    assert cond.wait_for(lambda: got, WAIT_S)
                latency = time.monotonic() - t0
                assert flood.refused > 0
            assert got[0].engaged
            assert got[0].reason == "flood test"
            assert latency < 3.0, latency  # the public port would take > 10 s, or fail
            sub.undeclare()
        finally:
            robot.close()



@pytest.mark.slow
def test_stop_reaches_every_robot_of_a_team_during_a_flood(certs, tmp_path):
    """A secured real-time team of 3 agents; the operator's stop under a flood (about 60 s)."""
    run, public, local = start_secure_run(certs, TEAM, 3, duration=600.0, out=tmp_path / "run",
                                          logs=tmp_path / "logs")
    operator = f"tls/127.0.0.1:{local}"
    try:
        with environment(tls_env(TlsFiles.in_dir(certs, f"operator.{TEAM}"))):
            wait_team(operator, TEAM, 3, timeout=300.0, alive=lambda: run.poll() is None)
            with HandshakeFlood("127.0.0.1", public, rate=RATE) as flood:
                seconds, acked, error = timed_stop(operator, TEAM, 3, wait_s=20.0)
                assert flood.refused > 0
        assert error is None
        assert acked == 3
        assert seconds < 10.0  # a session on the flooded port fails after 10 s
    finally:
        end_run(run, grace=60.0)
