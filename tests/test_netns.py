"""A team over three "hosts": network namespaces joined by veth pairs on a bridge.

Each namespace (site) has its own router, from the configs that ``swarm deploy sites``
writes, and the routers are linked (b to a, c to a and b). Agents are split across the
sites; the world-sim sits on site a, the shape server on site b. The bridge lives in a
fourth namespace, so nothing of the host's own network is touched. Needs root and
iproute2 (``ip netns``); .ci/run runs as root. Every namespace is deleted at the end,
also when the test fails.
"""

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from faultkit import position_errors
from prockit import ReadyProcess
from runkit import assert_same_summary, reference

from swarm_agent.bus import keys
from swarm_agent.bus.security import TlsFiles, tls_env
from swarm_agent.deploy.certs import make_team_certs
from swarm_agent.deploy.sites import Site, write_sites
from swarm_agent.procgroup import ProcessGroup
from world_sim.rundir import read_run_dir

pytestmark = [pytest.mark.slow, pytest.mark.zenoh]
PY = [sys.executable, "-m"]
WAIT_S = 120.0
SITES = ("a", "b", "c")
#: Agents per site (6 robots); world-sim on a, shape server on b.
SPLIT = {"a": (0, 1), "b": (2, 3), "c": (4, 5)}
ROLES = {"a": ("world-sim",), "b": ("shape-server",), "c": ()}
WATCH = """
import sys, time, zenoh
from swarm_agent.bus.session import open_client
with open_client(sys.argv[1]) as s:
    def on(sample):
        sign = '+' if sample.kind == zenoh.SampleKind.PUT else '-'
        print(sign, sample.key_expr, flush=True)
    sub = s.liveliness().declare_subscriber(sys.argv[2], on, history=True)
    print('watching', flush=True)
    sys.stdin.read()
"""


def _ip(*args):
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)


class Hosts:
    """Three site namespaces and a hub namespace with the bridge; deleted on exit."""

    def __init__(self):
        tag = uuid.uuid4().hex[:5]
        self.hub = f"nsb{tag}h"
        self.ns = {s: f"nsb{tag}{s}" for s in SITES}
        self.addr = {s: f"10.213.7.{k + 1}" for k, s in enumerate(SITES)}
        self.tag = tag

    def __enter__(self):
        try:
            _ip("netns", "add", self.hub)
            _ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
            _ip("-n", self.hub, "link", "set", "br0", "up")
            for s, ns in self.ns.items():
                _ip("netns", "add", ns)
                _ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name",
                    f"v{self.tag}{s}", "netns", self.hub)
                _ip("-n", ns, "addr", "add", f"{self.addr[s]}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", self.hub, "link", "set", f"v{self.tag}{s}", "master", "br0", "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc):
        for ns in (*self.ns.values(), self.hub):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True,
                                  check=False).stdout.split()
            for pid in pids:  # anything the test left running in there
                with contextlib.suppress(ProcessLookupError):
                    os.kill(int(pid), signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, check=False)
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True,
                              check=False).stdout
        assert self.tag not in left, f"namespaces left behind: {left}"

    def argv(self, site, argv):
        return ["ip", "netns", "exec", self.ns[site], *argv]


def _need_netns():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("the namespace test needs root and iproute2 in CI")
        pytest.skip("needs root and iproute2 (ip netns)")


class Team:
    """The team's processes across the hosts, from the files of ``swarm deploy sites``."""

    def __init__(self, hosts, tmp_path, *, team, secure, mode, robots=6):
        self.hosts, self.tmp, self.team, self.mode, self.robots = hosts, tmp_path, team, mode, robots
        self.certs = None
        if secure:
            self.certs = tmp_path / "certs"
            # 127.0.0.1 too: each site's operator's router listens on its loopback
            make_team_certs(self.certs, team=team, robots=robots,
                            router_hosts=(*hosts.addr.values(), "127.0.0.1"))
        sites = [Site(s, hosts.addr[s], SPLIT[s], ROLES[s]) for s in SITES]
        self.dirs = write_sites(tmp_path / "sites", sites, robots=robots, team=team, mode=mode,
                                secure=secure, cert_dir=str(self.certs) if secure else None)
        self.group = ProcessGroup(tmp_path)
        self.routers = {}

    def env(self, cn):
        if self.certs is None:
            return {"SWARM_TLS_CA": "", "SWARM_TLS_CERT": "", "SWARM_TLS_KEY": ""}
        return tls_env(TlsFiles.in_dir(self.certs, f"{cn}.{self.team}"))

    def start_router(self, site, name="router"):
        """The site's public router, or (``name="operator-router"``, secure) the operator's."""
        key = site if name == "router" else f"{site}-{name}"
        self.routers[key] = ReadyProcess(self.hosts.argv(site, [
            str(Path(sys.executable).parent / "swarm"), "deploy", "router", "--config",
            str(self.dirs[site] / f"{name}.json5")]), ready="ready zid=", timeout=WAIT_S)

    def kill_router(self, site):
        self.routers.pop(site).close(grace=0)

    def start(self, *, agent_faults=None):
        for s in SITES:
            self.start_router(s)
        if self.certs is not None:  # each site's processes use its operator's router
            for s in SITES:
                self.start_router(s, "operator-router")
        for s in SITES:
            cfg = str(self.dirs[s] / "team.json")
            if "shape-server" in ROLES[s]:
                self.group.start("shape", self.hosts.argv(s, [*PY, "shape_server.cli",
                                 "--scenario", "S2", "--config", cfg]), self.env("shape-server"))
            for i in SPLIT[s]:
                extra = ["--faults", agent_faults] if agent_faults and s != "a" else []
                self.group.start(f"agent-{i}", self.hosts.argv(s, [
                    *PY, "swarm_agent.cli.agent_cmd", "--id", str(i), "--robots",
                    str(self.robots), "--mode", self.mode, *extra, "--config", cfg]),
                    self.env(f"robot-{i}"))

    def watcher(self, site):
        """A liveliness watcher on ``site`` (a process inside its namespace)."""
        return ReadyProcess(self.hosts.argv(site, [
            sys.executable, "-c", WATCH,
            json.loads((self.dirs[site] / "team.json").read_text())["connect"],
            keys.alive_wildcard(self.team)]), ready="watching", timeout=WAIT_S, grace=0,
            stdin=subprocess.PIPE, env={**os.environ, **self.env("operator")})

    def world(self, out, *, duration, dt=0.05, extra=()):
        return self.group.start("world", self.hosts.argv("a", [
            *PY, "world_sim.cli", "--scenario", "S2", "--robots", str(self.robots),
            "--mode", self.mode, "--duration", repr(duration), "--dt", repr(dt),
            "--wait-s", str(WAIT_S), "--out", str(out), "--no-figures", *extra,
            "--config", str(self.dirs["a"] / "team.json")]), self.env("world-sim"))

    def close(self):
        try:
            self.group.stop()
        finally:
            for site in list(self.routers):
                self.kill_router(site)


@pytest.mark.parametrize("secure", [False, True], ids=["open", "secure"])
def test_three_hosts_lockstep_equals_in_process(secure, tmp_path):
    _need_netns()
    duration = 5.0
    with Hosts() as hosts:
        team = Team(hosts, tmp_path, team="hosts", secure=secure, mode="lockstep")
        try:
            team.start()
            out = tmp_path / "run"
            world = team.world(out, duration=duration)
            assert world.wait(timeout=400) == 0, team.group.tail("world")
            assert not {n: c for n, c in team.group.exited().items() if n != "world"}
        finally:
            team.close()
    summary, _ = read_run_dir(out)
    assert_same_summary(reference("S2", 6, duration, gains="fuzzy"), summary)
    assert summary["distributed"]["missing_commands"] == 0


LINKS = "*:drop=0.1,delay_ms=40,jitter_ms=20,seed=5"


def test_three_hosts_realtime_survive_a_router_restart_and_lossy_links(tmp_path):
    """Real time, 6 robots, 60 s, lossy links, and site c's router restarts.

    The agents of sites b and c send through 10 % loss and 40 +- 20 ms delay; site c's
    router is SIGKILLed at t ~ 10 s and restarted.
    """
    _need_netns()
    duration, dt = 60.0, 0.1
    with Hosts() as hosts:
        team = Team(hosts, tmp_path, team="hosts", secure=False, mode="realtime")
        watcher = None
        try:
            team.start(agent_faults=LINKS)
            watcher = team.watcher("a")
            events = watcher.lines
            every = {keys.alive_key("hosts", "agent", i) for i in range(6)}
            up: set[str] = set()  # every agent's token, seen from site a (the far ones via links)
            events.until(lambda s: s.startswith("+ ") and (up.add(s[2:]) or every <= up),
                         what="every agent's token at site a")
            out = tmp_path / "run"
            world = team.world(out, duration=duration, dt=dt, extra=["--faults",
                                                                     LINKS.replace("*", "cmd")])
            log0 = out / "robot_04.csv"
            deadline = time.monotonic() + WAIT_S
            while not (log0.exists() and len(log0.read_text().splitlines()) > 100):
                assert time.monotonic() < deadline, "no 10 s of logged run"
                assert world.poll() is None, team.group.tail("world")
                time.sleep(0.2)
            team.kill_router("c")
            gone = {keys.alive_key("hosts", "agent", i) for i in SPLIT["c"]}
            seen: set[str] = set()
            events.until(lambda s: s.startswith("- ") and (seen.add(s[2:]) or gone <= seen),
                         timeout=30, what="site c's agents to vanish at site a")
            team.start_router("c")
            back: set[str] = set()
            events.until(lambda s: s.startswith("+ ") and (back.add(s[2:]) or gone <= back),
                         timeout=60, what="site c's agents back at site a")
            assert world.wait(timeout=300) == 0, team.group.tail("world")
            assert not {n: c for n, c in team.group.exited().items() if n != "world"}
        finally:
            if watcher is not None:
                watcher.close()
            team.close()
    summary, logs = read_run_dir(out)
    err = position_errors(logs)
    assert err[-1].max() < 0.3, err[-1]  # converged, the far site's robots included
    health = summary["distributed"]["agent_health"]
    dropped = sum(h["counters"].get("fault_dropped", 0) for k, h in health.items() if int(k) >= 2)
    assert dropped > 0  # the far sites' traffic did go through the injected loss
