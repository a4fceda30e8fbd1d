"""Per-host configs of a team that spans several sites: one router per site, two if secure.

``swarm deploy sites --robots 6 --site a=10.0.0.1:0-1 --site b=10.0.0.2:2-3 ...`` writes,
for each site, a folder with:

- ``router.json5``: the site's router, listening on the site's address, linked to the
  routers of every earlier site (a full mesh: any one site's router can restart and the
  others still reach each other), no scouting; secure: mutual TLS with the ``router``
  certificate and the team's access control.
- secure only, ``operator-router.json5``: the site's **operator's router**, a router process
  of its own on the host's loopback (port: the public one + 1 unless the site says), linked
  to the site's public router. It has its own session table and TLS accept loop, so a
  robot's certificate that fills the public router's table, or a handshake flood on the
  public port, does not keep the site's processes or the operator's ``swarm stop`` out
  (docs/security.md, "The operator's router"); the site's processes use it.
- ``team.json``: the ``--config`` file of every process on that host (team, the local
  router's endpoint, the controller settings).
- ``site.json``: which processes run there (agents' ids, shape server, world-sim).
- ``start.sh``: the commands that start them, in order.

tests/test_netns.py builds three network namespaces and runs a team from these files.
"""

from __future__ import annotations

import json
import re
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm_agent.bus import keys
from swarm_agent.bus.security import acl_config
from swarm_agent.bus.session import DEFAULT_LEASE_MS
from swarm_agent.config_io import params_to_dict
from swarm_agent.core import ControllerParams, RobotParams

from .certs import common_name

__all__ = ["ROLES", "Site", "parse_site", "write_sites"]

#: Processes a site can host besides agents.
ROLES = ("shape-server", "world-sim")
_SITE_RE = re.compile(r"([A-Za-z0-9_-]{1,32})=([0-9A-Za-z.:\[\]-]+?)(?::(\d{1,5}))?:([0-9,\-]*)"
                      r"((?:\+(?:shape-server|world-sim))*)")


@dataclass(frozen=True)
class Site:
    """One site: its name, its router's address and port, its agents and other roles."""

    name: str
    host: str
    agents: tuple[int, ...]
    roles: tuple[str, ...] = ()
    port: int = 7447
    #: The secure profile's operator's router on the host's loopback (default: ``port + 1``).
    operator_port: int | None = None

    @property
    def local_port(self) -> int:
        """Port of the site's operator's router (secure profile), on 127.0.0.1."""
        return self.operator_port if self.operator_port is not None else self.port + 1


def _ids(text: str) -> tuple[int, ...]:
    out: list[int] = []
    for part in filter(None, text.split(",")):
        lo, _, hi = part.partition("-")
        a, b = int(lo), int(hi or lo)
        if b < a:
            raise ValueError(f"bad id range {part!r}")
        out.extend(range(a, b + 1))
    return tuple(out)


def parse_site(spec: str) -> Site:
    """Parse ``NAME=HOST[:PORT]:IDS[+shape-server][+world-sim]``, e.g. ``a=10.0.0.1:0-2+world-sim``.

    Raises
    ------
    ValueError
        On a malformed spec.
    """
    m = _SITE_RE.fullmatch(spec)
    if m is None:
        raise ValueError(f"--site must be NAME=HOST[:PORT]:IDS[+shape-server][+world-sim], "
                         f"e.g. a=10.0.0.1:0-2+world-sim; got {spec!r}")
    name, host, port, ids, roles = m.groups()
    p = int(port) if port else 7447
    if not 1 <= p <= 65535:
        raise ValueError(f"--site {name}: port must be in [1, 65535], got {p}")
    return Site(name, host, _ids(ids), tuple(r for r in roles.split("+") if r), p)


def _check(sites: list[Site], robots: int) -> None:
    names = [s.name for s in sites]
    if len(set(names)) != len(names):
        raise ValueError(f"site names must differ, got {names}")
    ids = [i for s in sites for i in s.agents]
    if sorted(ids) != list(range(robots)):
        raise ValueError(f"the sites' agents must be robots 0-{robots - 1}, each once; got "
                         f"{sorted(ids)}")
    for role in ROLES:
        where = [s.name for s in sites if role in s.roles]
        if len(where) != 1:
            raise ValueError(f"exactly one site must run the {role} (+{role}); got {where}")


def _router(site: Site, earlier: list[Site], *, proto: str, team: str, robots: int,
            cert_dir: str | None) -> dict[str, Any]:
    conf: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [f"{proto}/{site.host}:{site.port}"]},
        "connect": {"endpoints": [f"{proto}/{s.host}:{s.port}" for s in earlier]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": DEFAULT_LEASE_MS}}},
    }
    if cert_dir is not None:
        d = cert_dir.rstrip("/")
        cn = common_name("router", team)  # team-scoped: router.{team} (docs/security.md)
        conf["transport"]["link"]["tls"] = {
            "root_ca_certificate": f"{d}/ca.pem", "enable_mtls": True,
            "listen_certificate": f"{d}/{cn}.pem", "listen_private_key": f"{d}/{cn}.key",
            "connect_certificate": f"{d}/{cn}.pem", "connect_private_key": f"{d}/{cn}.key",
            "verify_name_on_connect": True}
        conf["access_control"] = acl_config(team, robots)
    return conf


def _operator_router(site: Site, *, team: str, robots: int, cert_dir: str) -> dict[str, Any]:
    """The site's operator's router: loopback, its own table, linked to the site's router."""
    conf = _router(site, [], proto="tls", team=team, robots=robots, cert_dir=cert_dir)
    conf["listen"] = {"endpoints": [f"tls/127.0.0.1:{site.local_port}"]}
    conf["connect"] = {"endpoints": [f"tls/{site.host}:{site.port}"]}
    return conf


def _start_script(site: Site, *, robots: int, scenario: str, mode: str,
                  cert_dir: str | None, team: str) -> str:
    q = shlex.quote
    lines = ["#!/bin/sh", f"# Site {site.name}: its router, then its processes "
             "(generated by `swarm deploy sites`).", "set -eu", 'cd "$(dirname "$0")"']

    def tls(cn: str) -> str:
        if cert_dir is None:
            return ""
        d = cert_dir.rstrip("/")
        return (f"SWARM_TLS_CA={q(d + '/ca.pem')} SWARM_TLS_CERT={q(f'{d}/{cn}.pem')} "
                f"SWARM_TLS_KEY={q(f'{d}/{cn}.key')} ")

    lines.append("swarm deploy router --config router.json5 &")
    if cert_dir is not None:
        lines.append("swarm deploy router --config operator-router.json5 &")
    if "shape-server" in site.roles:
        lines.append(f"{tls(f'shape-server.{team}')}shape-server --scenario {scenario} "
                     "--config team.json &")
    for i in site.agents:
        lines.append(f"{tls(f'robot-{i}.{team}')}swarm-agent --id {i} --robots {robots} "
                     f"--mode {mode} --config team.json &")
    if "world-sim" in site.roles:
        lines.append(f"{tls(f'world-sim.{team}')}world-sim --scenario {scenario} --robots "
                     f"{robots} --mode {mode} --wait-s 300 --out runs/{scenario}-{team} "
                     "--config team.json")
    lines.append("wait")
    return "\n".join(lines) + "\n"


def write_sites(out: Path, sites: list[Site], *, robots: int, team: str = keys.DEFAULT_TEAM,
                scenario: str = "S2", mode: str = "lockstep", secure: bool = False,
                cert_dir: str | None = None,
                params: ControllerParams | None = None) -> dict[str, Path]:
    """Write one folder per site under ``out``; return site name -> folder.

    Parameters
    ----------
    sites : list of Site
        In order; each site's router links to the routers of the sites before it.
    secure : bool
        Mutual TLS and access control; certificates are read from ``cert_dir`` (default
        ``certs``, relative to the site's folder). Make them with ``swarm deploy certs
        --router-host`` naming every site's host.
    params : ControllerParams, optional
        Controller settings for ``team.json`` (default: ``ControllerParams()``).

    Raises
    ------
    ValueError
        On bad sites (ids not 0..robots-1 each once, not exactly one shape server and one
        world-sim, duplicate names), team, or mode.
    """
    keys.validate_team(team)
    if not 2 <= robots <= 200:
        raise ValueError(f"robots must be in [2, 200], got {robots}")
    if mode not in ("lockstep", "realtime"):
        raise ValueError(f"mode must be lockstep or realtime, got {mode!r}")
    _check(sites, robots)
    if secure:  # each site's operator's router listens on its own host's loopback
        # Listeners clash only on one machine: sites named by one host address share it (the
        # loopback of 10.0.0.1 is not the loopback of 10.0.0.2).
        taken: dict[tuple[str, str, int], str] = {}
        for site in sites:
            for where in ((site.host, site.host, site.port),
                          (site.host, "127.0.0.1", site.local_port)):
                if where in taken:
                    raise ValueError(f"site {site.name}: port {where[2]} on {where[1]} is "
                                     f"also site {taken[where]}'s (the operator's router of "
                                     f"a secure site takes the site's port + 1)")
                taken[where] = site.name
    proto = "tls" if secure else "tcp"
    cdir = (cert_dir or "certs") if secure else None
    tables = params_to_dict(params or ControllerParams(), RobotParams())
    made: dict[str, Path] = {}
    for k, site in enumerate(sites):
        d = Path(out) / site.name
        d.mkdir(parents=True, exist_ok=True)
        conf = _router(site, sites[:k], proto=proto, team=team, robots=robots, cert_dir=cdir)
        (d / "router.json5").write_text(json.dumps(conf, indent=2) + "\n")
        local = f"{proto}/{site.host}:{site.port}"
        extra: dict[str, Any] = {}
        if cdir is not None:
            op = _operator_router(site, team=team, robots=robots, cert_dir=cdir)
            (d / "operator-router.json5").write_text(json.dumps(op, indent=2) + "\n")
            local = extra["operator_router"] = op["listen"]["endpoints"][0]
        (d / "team.json").write_text(json.dumps(
            {"team": team, "connect": local, **tables}, indent=1) + "\n")
        (d / "site.json").write_text(json.dumps(
            {"site": site.name, "team": team, "robots": robots, "agents": list(site.agents),
             "roles": list(site.roles), "router": f"{proto}/{site.host}:{site.port}",
             **extra, "peers": conf["connect"]["endpoints"], "scenario": scenario,
             "mode": mode, "cert_dir": cdir}, indent=1) + "\n")
        script = d / "start.sh"
        script.write_text(_start_script(site, robots=robots, scenario=scenario, mode=mode,
                                        cert_dir=cdir, team=team))
        script.chmod(0o755)
        made[site.name] = d
    return made
