"""The deployment files' two-router shape under attack, and the router pair's link breaking.

``swarm deploy compose --secure`` and ``swarm deploy sites --secure`` write, beside each
public router, an operator's router: a router process of its own (its own session table,
its own TLS accept loop) linked to the public one, which the team's processes and the
operator's ``swarm stop`` use. No container engine runs here, so the compose shape is run
from its own generated router configs with ``swarm deploy router --config`` (the paths of
``/certs`` and the service names rewritten to a folder and to loopback); the sites' configs
run as written. Real certificates, real router processes, a real ``swarm stop``.

The link between the two routers is a session the operator's router opened: if the public
router dies, the stop path from the operator's router to the robots on the public one is cut
(the robots on the operator's router still get it), and the operator's router opens the link
again, by itself, once the public router is back.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from floodkit import SessionFill, Stops, opens
from prockit import ReadyProcess

from swarm_agent.bus import keys, schema
from swarm_agent.bus.security import TlsFiles, secure_client_config, tls_env
from swarm_agent.bus.session import free_tcp_port
from swarm_agent.deploy.certs import make_team_certs
from swarm_agent.deploy.compose import OPERATOR_PORT, compose_document, write_compose
from swarm_agent.deploy.sites import Site, write_sites

pytestmark = pytest.mark.zenoh

TEAM = "dp"
ROBOTS = 3
SWARM = str(Path(sys.executable).parent / "swarm")
WAIT_S = 60.0


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_team_certs(d, team=TEAM, robots=ROBOTS)
    return d


def _files(certs, role):
    return TlsFiles.in_dir(certs, f"{role}.{TEAM}")


def _router(conf_path):
    return ReadyProcess([SWARM, "deploy", "router", "--config", str(conf_path)],
                        ready="ready zid=", timeout=WAIT_S, grace=5.0)


def _opens(endpoint, certs, role="operator", timeout_ms=3000):
    return opens(endpoint, _files(certs, role), timeout_ms)


def _swarm_stop(endpoint, certs, reason):
    env = {**os.environ, **tls_env(_files(certs, "operator"))}
    return subprocess.run([SWARM, "stop", "--connect", endpoint, "--team", TEAM,
                           "--wait-s", "0", "--reason", reason],
                          capture_output=True, text=True, timeout=120, env=env)


def _until_delivered(op, robot, *, timeout, tag):
    """Put stops from the open session ``op`` until ``robot`` gets one; seconds it took."""
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < timeout:
        k += 1
        op.put(keys.stop_key(TEAM), schema.encode_stop(
            schema.StopMsg(True, time.time(), "test", f"{tag}-{k}")))
        if robot.wait_reason(f"{tag}-{k}", 0.25) is not None:
            return time.monotonic() - t0
    return None


def _stop_gets_through_a_full_public_router(public, operator, robot_at, certs):
    """Fill ``public`` with robot-1's certificate; a swarm stop via ``operator`` reaches ``robot_at``."""
    robot = Stops(robot_at, TEAM, _files(certs, "robot-0"))
    try:
        with zenoh.open(secure_client_config(operator, _files(certs, "operator"))) as op:
            assert _until_delivered(op, robot, timeout=WAIT_S, tag="link") is not None
        with SessionFill(public, certs, f"robot-1.{TEAM}") as fill:
            assert fill.count >= 100, fill.count
            assert not _opens(public, certs)  # the attack works on the public router
            assert _opens(operator, certs)  # the operator's router has its own table
            t0 = time.monotonic()
            done = _swarm_stop(operator, certs, "deploy shape")
            assert done.returncode == 0, done.stdout + done.stderr
            t_recv = robot.wait_reason("deploy shape", 10.0)
            assert t_recv is not None, robot.got
        return t_recv - t0
    finally:
        robot.close()


def test_the_secure_compose_files_run_two_routers_and_the_stop_survives_a_full_public_one(
        certs, tmp_path):
    doc = compose_document(robots=ROBOTS, team=TEAM, secure=True)
    svc = doc["services"]
    op = svc["operator-router"]
    assert op["ports"] == [f"127.0.0.1:{OPERATOR_PORT}:{OPERATOR_PORT}"]  # loopback only
    assert svc["router"]["ports"] == ["0.0.0.0:7447:7447"]
    for name, s in svc.items():
        if not name.endswith("router"):
            assert s["command"][s["command"].index("--connect") + 1] == \
                f"tls/operator-router:{OPERATOR_PORT}", name
            assert "operator-router" in s["depends_on"], name
    files = write_compose(tmp_path / "c", robots=ROBOTS, team=TEAM, secure=True,
                          env_file=False)
    assert json.loads(files["operator-router.json5"])["connect"]["endpoints"] == [
        "tls/router:7447"]
    # The router certificate names the operator's router's service (clients check it).
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((certs / f"router.{TEAM}.pem").read_bytes())
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "operator-router" in names.get_values_for_type(x509.DNSName)
    # Run both configs as written, /certs -> the folder, the service names -> loopback.
    public, local = free_tcp_port(), free_tcp_port()
    for name, listen, dial in (("router.json5", public, None),
                               ("operator-router.json5", local, public)):
        text = files[name].replace("/certs/", f"{certs}/")
        conf = json.loads(text)
        assert conf["access_control"]["default_permission"] == "deny"
        conf["listen"]["endpoints"] = [f"tls/127.0.0.1:{listen}"]
        if dial is not None:
            conf["connect"]["endpoints"] = [f"tls/localhost:{dial}"]  # a name, checked
        (tmp_path / name).write_text(json.dumps(conf))
    with _router(tmp_path / "router.json5"), _router(tmp_path / "operator-router.json5"):
        took = _stop_gets_through_a_full_public_router(
            f"tls/127.0.0.1:{public}", f"tls/127.0.0.1:{local}", f"tls/127.0.0.1:{public}",
            certs)
    assert took < 5.0, took  # a swarm stop process: its interpreter's start-up is in it
    print(f"compose shape: swarm stop through the operator's router {took:.2f} s")


def test_the_secure_sites_configs_run_an_operators_router_per_site(certs, tmp_path):
    """Two sites on loopback: a full site-a public router; the stop reaches site b's robot."""
    pa, pb, oa, ob = (free_tcp_port() for _ in range(4))
    sites = [Site("a", "127.0.0.1", (0,), ("world-sim",), pa, oa),
             Site("b", "127.0.0.1", (1, 2), ("shape-server",), pb, ob)]
    dirs = write_sites(tmp_path / "sites", sites, robots=ROBOTS, team=TEAM, secure=True,
                       cert_dir=str(certs))
    for s, local in (("a", oa), ("b", ob)):
        team = json.loads((dirs[s] / "team.json").read_text())
        assert team["connect"] == f"tls/127.0.0.1:{local}"  # the site's processes
        assert "operator-router.json5" in (dirs[s] / "start.sh").read_text()
    routers = []
    try:
        for s in ("a", "b"):
            routers.append(_router(dirs[s] / "router.json5"))
            routers.append(_router(dirs[s] / "operator-router.json5"))
        # site a's operator's router -> a's full public router -> b's public router
        took = _stop_gets_through_a_full_public_router(
            f"tls/127.0.0.1:{pa}", f"tls/127.0.0.1:{oa}", f"tls/127.0.0.1:{pb}", certs)
    finally:
        for r in routers:
            r.close()
    assert took < 5.0, took
    print(f"sites: swarm stop through site a's operator's router to site b {took:.2f} s")


def test_secure_sites_refuse_two_routers_on_one_port(tmp_path):
    sites = [Site("a", "127.0.0.1", (0,), ("world-sim", "shape-server"), 7447),
             Site("b", "127.0.0.1", (1, 2), (), 7448)]  # a's operator's router takes 7448
    with pytest.raises(ValueError, match=r"port 7448 on 127\.0\.0\.1 is also site a's"):
        write_sites(tmp_path, sites, robots=ROBOTS, team=TEAM, secure=True)
    write_sites(tmp_path, sites, robots=ROBOTS, team=TEAM)  # the open profile has one each
    done = subprocess.run([SWARM, "deploy", "sites", "--robots", "3", "--secure",
                           "--site", "a=127.0.0.1:7447:0+world-sim+shape-server",
                           "--site", "b=127.0.0.1:7448:1-2", "--out", str(tmp_path / "cli")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stdout + done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    # Two hosts: each operator's router is on its own host's loopback, so one port is fine
    # (tests/test_netns.py runs such a team).
    apart = [Site("a", "10.213.7.1", (0,), ("world-sim", "shape-server"), 7447),
             Site("b", "10.213.7.2", (1, 2), (), 7447)]
    write_sites(tmp_path / "apart", apart, robots=ROBOTS, team=TEAM, secure=True)


def test_when_the_public_router_dies_the_operators_router_relinks_once_it_is_back(
        certs, tmp_path):
    """The pair's link breaking: kill (SIGKILL) the public router and start it again.

    While it is down, a stop from the operator's router still reaches a robot on the
    operator's router and cannot reach one on the public router (there is none: its
    session is gone); once the public router is back on its port, the operator's router
    opens the link again by itself and a stop reaches a robot that reconnected there.
    """
    public, local = free_tcp_port(), free_tcp_port()
    write_sites(tmp_path / "s", [Site("a", "127.0.0.1", tuple(range(ROBOTS)),
                                      ("world-sim", "shape-server"), public, local)],
                robots=ROBOTS, team=TEAM, secure=True, cert_dir=str(certs))
    conf_pub, conf_op = tmp_path / "s/a/router.json5", tmp_path / "s/a/operator-router.json5"
    pub_ep, op_ep = f"tls/127.0.0.1:{public}", f"tls/127.0.0.1:{local}"
    pub = _router(conf_pub)
    oprouter = _router(conf_op)
    near = far = None
    try:
        near = Stops(op_ep, TEAM, _files(certs, "robot-0"))  # a team process on the host
        far = Stops(pub_ep, TEAM, _files(certs, "robot-1"))  # a robot on the network
        with zenoh.open(secure_client_config(op_ep, _files(certs, "operator"))) as op:
            assert _until_delivered(op, far, timeout=WAIT_S, tag="up") is not None
            far.close()
            far = None
            pub.close(grace=0)  # SIGKILL: the link and the robot's session break
            assert _until_delivered(op, near, timeout=10.0, tag="down") is not None
            t_back = time.monotonic()
            pub = _router(conf_pub)
            restart = time.monotonic() - t_back
            far = Stops(pub_ep, TEAM, _files(certs, "robot-1"))
            relink = _until_delivered(op, far, timeout=WAIT_S, tag="back")
            assert relink is not None, "the operator's router never linked again"
    finally:
        for s in (near, far):
            if s is not None:
                s.close()
        oprouter.close()
        pub.close()
    # zenoh's connect retry (1 s, doubling, at most 4 s by default) bounds the relink
    assert relink < 15.0, relink
    print(f"link: public router up again in {restart:.2f} s, stop through the link "
          f"{relink:.2f} s after that")


@pytest.mark.slow
def test_robots_behind_a_dead_public_router_are_stopped_by_the_deadman(certs, tmp_path):
    """Two secure sites in real time; site b's public router dies, then comes back.

    Site a runs the world-sim, the shape server and agent 0 on its operator's router; site
    b runs agents 1 and 2 on its own. Their only path to the world-sim is site b's
    operator's router -> site b's public router -> site a's public router -> site a's
    operator's router. With site b's public router SIGKILLed, the world-sim loses their
    tokens and commands, and applies zero wheels to robots 1 and 2 (its deadman) while
    robot 0 drives on; site b's router started again, the links come back by themselves
    and robots 1 and 2 drive again.
    """
    from faultkit import Ticks
    from prockit import wait_until

    from swarm_agent.bus.session import LivelinessWatch
    from swarm_agent.procgroup import ProcessGroup
    from world_sim.rundir import read_run_dir

    dt, duration = 0.1, 40.0
    pa, pb, oa, ob = (free_tcp_port() for _ in range(4))
    sites = [Site("a", "127.0.0.1", (0,), ("world-sim", "shape-server"), pa, oa),
             Site("b", "127.0.0.1", (1, 2), (), pb, ob)]
    dirs = write_sites(tmp_path / "sites", sites, robots=ROBOTS, team=TEAM, secure=True,
                       mode="realtime", cert_dir=str(certs))
    cfg = {s: str(dirs[s] / "team.json") for s in dirs}
    py = [sys.executable, "-m"]
    routers = {}
    out = tmp_path / "run"
    try:
        for s in ("a", "b"):
            routers[s] = _router(dirs[s] / "router.json5")
            routers[f"{s}-op"] = _router(dirs[s] / "operator-router.json5")
        with ProcessGroup(tmp_path) as group, zenoh.open(secure_client_config(
                f"tls/127.0.0.1:{oa}", _files(certs, "operator"))) as mon, \
                LivelinessWatch(mon, keys.alive_wildcard(TEAM)) as watch, \
                Ticks(mon, TEAM) as ticks:
            def tls(cn):
                return tls_env(_files(certs, cn))

            group.start("shape", [*py, "shape_server.cli", "--scenario", "S2", "--config",
                                  cfg["a"]], tls("shape-server"))
            for i, s in ((0, "a"), (1, "b"), (2, "b")):
                group.start(f"agent-{i}", [*py, "swarm_agent.cli.agent_cmd", "--id", str(i),
                                           "--robots", str(ROBOTS), "--mode", "realtime",
                                           "--config", cfg[s]], tls(f"robot-{i}"))
            want = [keys.alive_key(TEAM, "agent", i) for i in range(ROBOTS)]
            watch.wait_for(want, timeout=120.0,
                           abort=lambda: str(group.exited()) if group.exited() else None)
            world = group.start("world", [*py, "world_sim.cli", "--scenario", "S2",
                                          "--robots", str(ROBOTS), "--mode", "realtime",
                                          "--duration", repr(duration), "--dt", repr(dt),
                                          "--out", str(out), "--no-figures", "--config",
                                          cfg["a"]], tls("world-sim"))
            ticks.wait(round(8.0 / dt), timeout=120.0)
            routers.pop("b").close(grace=0)  # SIGKILL
            k_kill = ticks.last
            gone = {keys.alive_key(TEAM, "agent", i) for i in (1, 2)}
            wait_until(lambda: not gone & watch.alive(), timeout=10.0,
                       what="site b's agents' tokens to vanish at site a")
            ticks.wait(k_kill + round(4.0 / dt), timeout=60.0)  # 4 s of team time without b
            k_back = ticks.last
            routers["b"] = _router(dirs["b"] / "router.json5")
            wait_until(lambda: gone <= watch.alive(), timeout=60.0,
                       what="site b's agents back at site a")
            k_relinked = ticks.last
            assert world.wait(timeout=300) == 0, group.tail("world")
    finally:
        for r in routers.values():
            r.close()
    _, logs = read_run_dir(out)
    speed = [abs(g["vL"]) + abs(g["vR"]) for g in logs]
    t = logs[0]["t"]
    cut = (t > (k_kill + round(0.6 / dt)) * dt) & (t < k_back * dt)
    assert cut.sum() >= 20, cut.sum()  # at least 2 s of team time with site b cut off
    for i in (1, 2):
        assert float(speed[i][cut].max()) == 0.0, (i, speed[i][cut].max())  # the deadman
        after = t > k_relinked * dt + 1.0
        assert float(speed[i][after].max()) > 0.0, i  # driving again after the relink
    assert float(speed[0][cut].max()) > 0.0  # robot 0, on site a, drove on meanwhile
    print(f"deadman: site b cut off from tick {k_kill} to {k_back}, back at {k_relinked}")
