"""docker-compose files for a team on one host.

A router, the shape server, the world-sim and one container per agent, each connected to
the router by an explicit endpoint (no scouting). In the secure profile there are two
routers, as in ``swarm run --secure``: the **public** one (``router``, port 7447, published
for robots on the network) and the **operator's** (``operator-router``, port 7448, published
on the host's loopback only), a router of its own with its own session table and TLS accept
loop, linked to the public one; the team's services and the operator's ``swarm stop`` use
the operator's (docs/security.md, "The operator's router").

The router is the official ``eclipse/zenoh`` image (``zenohd``) with the REST plugin for
inspection, or (``router="python"``) this project's own image running ``swarm deploy router``
(a Python router; plugins such as REST do not load there). In the secure profile every
service gets only its own certificate and key (read-only file mounts), the endpoints are
``tls/``, the router enforces :func:`swarm_agent.bus.security.acl_config`, and REST is off:
the REST plugin talks to the router through its own local session, which the access control
does not see, so it would let anyone who reaches its port publish.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from swarm_agent.bus import keys
from swarm_agent.bus.keys import DEFAULT_TEAM
from swarm_agent.bus.security import ENV_CA, ENV_CERT, ENV_KEY, acl_config
from swarm_agent.core import SCENARIOS
from swarm_agent.extras import require

from .certs import common_name

__all__ = [
    "DEFAULT_BASE",
    "DEFAULT_CONTEXT",
    "IMAGE",
    "OPERATOR_PORT",
    "OPERATOR_ROUTER",
    "ZENOHD_IMAGE",
    "ComposeFiles",
    "build_context",
    "compose_document",
    "router_config",
    "write_compose",
]

#: The project's image (built from deploy/Dockerfile).
IMAGE = "nsb-swarm:0.1.0"
#: Official Zenoh router image, the same release as the Python binding.
ZENOHD_IMAGE = "eclipse/zenoh:1.10.2"
ROUTER_PORT = 7447
#: The operator's router of the secure profile: service name and port.
OPERATOR_ROUTER = "operator-router"
OPERATOR_PORT = 7448
REST_PORT = 8000
_ROUTERS = ("zenohd", "python")
#: Build context of the checked-in examples (deploy/<name>/ -> the repository's root).
DEFAULT_CONTEXT = "../.."
#: Base image of the build (``deploy/container-engine.sh base`` makes one where no registry is).
DEFAULT_BASE = "python:3.11-slim-bookworm"


class ComposeFiles(dict[str, str]):
    """File name -> text of a compose deployment (``docker-compose.yml``, ``router.json5``)."""


def router_config(*, robots: int, team: str, secure: bool, rest: bool,
                  operator: bool = False, public: str = "router") -> dict[str, Any]:
    """Config of the compose file's router (JSON, read by zenohd and by ``swarm deploy router``).

    ``operator``: the secure profile's operator's router instead, listening on port
    :data:`OPERATOR_PORT` and linked to the public router at ``public`` (a host name).
    """
    if operator and (not secure or rest):
        raise ValueError("the operator's router is the secure profile's, without REST")
    proto = "tls" if secure else "tcp"
    conf: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": [f"{proto}/0.0.0.0:{OPERATOR_PORT if operator else ROUTER_PORT}"]},
        **({"connect": {"endpoints": [f"tls/{public}:{ROUTER_PORT}"]}} if operator else {}),
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 1000}}},
    }
    if secure:
        cn = common_name("router", team)
        conf["transport"]["link"]["tls"] = {
            "root_ca_certificate": "/certs/ca.pem", "enable_mtls": True,
            "listen_certificate": f"/certs/{cn}.pem", "listen_private_key": f"/certs/{cn}.key",
            "connect_certificate": f"/certs/{cn}.pem", "connect_private_key": f"/certs/{cn}.key",
            "verify_name_on_connect": True}
        conf["access_control"] = acl_config(team, robots)
    if rest:
        conf["plugins"] = {"rest": {"http_port": REST_PORT}}
    return conf


def _tls(cn: str) -> tuple[dict[str, str], list[str]]:
    env = {ENV_CA: "/certs/ca.pem", ENV_CERT: f"/certs/{cn}.pem", ENV_KEY: f"/certs/{cn}.key"}
    vols = ["./certs/ca.pem:/certs/ca.pem:ro", f"./certs/{cn}.pem:/certs/{cn}.pem:ro",
            f"./certs/{cn}.key:/certs/{cn}.key:ro"]
    return env, vols


def compose_document(*, robots: int, scenario: str = "S2", team: str = DEFAULT_TEAM,
                     secure: bool = False, router: str = "zenohd",
                     mode: str = "lockstep", host_network: bool = False,
                     duration: float | None = None, context: str = DEFAULT_CONTEXT,
                     publish: str | None = None) -> dict[str, Any]:
    """The compose document (a dict; :func:`write_compose` writes it as YAML).

    Parameters
    ----------
    robots : int
        Number of agent services.
    scenario : str
        Preset the shape server and the world-sim run.
    team : str
        Key namespace.
    secure : bool
        Secure profile (``swarm deploy certs`` must have filled ``./certs``).
    router : str
        ``"zenohd"`` (official image, REST on port 8000 in the open profile) or ``"python"``.
    mode : str
        ``lockstep`` or ``realtime``.
    host_network : bool
        Every service in the host's network namespace (``network_mode: host``), connected to
        ``127.0.0.1:7447``: for hosts where the engine runs without bridge networking.
    duration : float, optional
        Length of the world-sim's run, s (default: the preset's).
    context : str
        Build context of the image (the repository's root, relative to the compose file):
        the first service of the image carries ``build:``, so ``docker-compose up --build``
        works from a checkout.
    publish : str, optional
        ``ADDR`` or ``ADDR:PORT`` (IPv4) the router's port is published on, on the host
        (PORT defaults to 7447; 0 lets the engine pick a free one). Default: ``127.0.0.1`` (loopback
        only) in the open profile, ``0.0.0.0`` in the secure profile (access control by
        certificate). Give ``0.0.0.0`` to let robots on the network reach an open router.

    Notes
    -----
    Every service of the image runs as ``${SWARM_UID:-10001}:${SWARM_GID:-10001}``;
    :func:`write_compose` writes a ``.env`` with the uid and gid of whoever generated the
    files, so the bind-mounted ``./runs`` and ``./certs`` (keys mode 600) belong to the
    container user without any ``chmod``/``chown``.
    """
    keys.validate_team(team)
    host_port = ROUTER_PORT
    if publish is not None:
        import ipaddress

        addr_text, _, port_text = publish.partition(":")
        try:
            ipaddress.IPv4Address(addr_text)
            host_port = int(port_text) if port_text else ROUTER_PORT
            if not 0 <= host_port <= 65535:
                raise ValueError
        except ValueError:
            raise ValueError(f"publish must be ADDR or ADDR:PORT such as 127.0.0.1:7447, "
                             f"got {publish!r}") from None
        publish = addr_text
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {', '.join(SCENARIOS)}, got {scenario!r}")
    if not 2 <= robots <= 200:
        raise ValueError(f"robots must be in [2, 200], got {robots}")
    if router not in _ROUTERS:
        raise ValueError(f"router must be one of {_ROUTERS}, got {router!r}")
    if duration is not None and not 0.0 < duration <= 86_400.0:
        raise ValueError(f"duration must be in (0, 86400] s, got {duration}")
    if mode not in ("lockstep", "realtime"):
        raise ValueError(f"mode must be lockstep or realtime, got {mode!r}")
    host = "127.0.0.1" if host_network else "router"
    endpoint = f"{'tls' if secure else 'tcp'}/{host}:{ROUTER_PORT}"
    if secure:  # the team's services use the operator's router (its own session table)
        endpoint = f"tls/{'127.0.0.1' if host_network else OPERATOR_ROUTER}:{OPERATOR_PORT}"
    rest = router == "zenohd" and not secure
    router_vols = ["./router.json5:/etc/zenoh/router.json5:ro"]
    if secure:
        cn = common_name("router", team)
        router_vols += ["./certs/ca.pem:/certs/ca.pem:ro", f"./certs/{cn}.pem:/certs/{cn}.pem:ro",
                        f"./certs/{cn}.key:/certs/{cn}.key:ro"]
    router_svc: dict[str, Any]
    if router == "zenohd":
        router_svc = {"image": ZENOHD_IMAGE, "command": ["-c", "/etc/zenoh/router.json5"]}
    else:
        router_svc = {"image": IMAGE, **_image_extras(context),
                      "command": ["swarm", "deploy", "router", "--config",
                                  "/etc/zenoh/router.json5"]}
    router_svc |= {"restart": "unless-stopped", "volumes": router_vols}
    if host_network:
        router_svc["network_mode"] = "host"
    else:
        addr = publish if publish is not None else ("0.0.0.0" if secure else "127.0.0.1")
        # host port 0: the engine picks a free one (``docker-compose port router 7447``)
        router_svc["ports"] = [f"{addr}:{host_port or ''}:{ROUTER_PORT}"]
        if rest:
            router_svc["ports"].append(f"127.0.0.1:{REST_PORT}:{REST_PORT}")
    services: dict[str, Any] = {"router": router_svc}
    if secure:
        # The operator's router: a process (container) of its own, so a robot's certificate
        # that fills the public router's session table, or a handshake flood on its port,
        # leaves the operator's stop and the team's services their own table and listener.
        op_vols = [f"./{OPERATOR_ROUTER}.json5:/etc/zenoh/router.json5:ro", *router_vols[1:]]
        op_svc: dict[str, Any] = (
            {"image": ZENOHD_IMAGE, "command": ["-c", "/etc/zenoh/router.json5"]}
            if router == "zenohd" else
            {"image": IMAGE, "user": _USER,
             "command": ["swarm", "deploy", "router", "--config", "/etc/zenoh/router.json5"]})
        op_svc |= {"depends_on": ["router"], "restart": "unless-stopped", "volumes": op_vols}
        if host_network:
            op_svc["network_mode"] = "host"
        else:  # the host's loopback only: the operator's swarm stop on the router's host
            op_svc["ports"] = [f"127.0.0.1:{OPERATOR_PORT}:{OPERATOR_PORT}"]
        services[OPERATOR_ROUTER] = op_svc
    # The first service of the image in dependency order builds it (compose v1 builds each
    # service that has ``build:``; the others wait for it through depends_on).
    builder = "router" if router == "python" else "shape-server"
    routers = list(services)
    after = routers if router == "python" else [*routers, "shape-server"]

    def service(cn: str, command: list[str], **extra: Any) -> dict[str, Any]:
        svc: dict[str, Any] = {"image": IMAGE, "command": command, "depends_on": list(after),
                               "restart": "on-failure"}
        if cn.startswith("shape-server") and builder == "shape-server":
            svc |= _image_extras(context)
            svc["depends_on"] = list(routers)
        else:
            svc["user"] = _USER
        if host_network:
            svc["network_mode"] = "host"
        if secure:
            env, vols = _tls(cn)
            svc["environment"] = env
            svc["volumes"] = vols
        for k, v in extra.items():  # volumes add up; anything else replaces
            svc[k] = svc.get(k, []) + v if k == "volumes" else v
        return svc

    common = ["--team", team, "--connect", endpoint]
    services["shape-server"] = service(common_name("shape-server", team),
                                       ["shape-server", "--scenario", scenario, *common])
    for i in range(robots):
        services[f"agent-{i}"] = service(common_name("robot", team, i), [
            "swarm-agent", "--id", str(i), "--robots", str(robots), "--mode", mode, *common])
    services["world-sim"] = service(
        common_name("world-sim", team),
        ["world-sim", "--scenario", scenario, "--robots", str(robots), "--mode", mode, *common,
         "--out", f"/runs/{scenario}-{team}", "--wait-s", "300",
         *(["--duration", repr(float(duration))] if duration is not None else [])],
        volumes=["./runs:/runs"], restart="no",
        depends_on=[*routers, "shape-server", *(f"agent-{i}" for i in range(robots))])
    return {"services": services}


#: The container user: the owner of ./runs and ./certs (``.env``), the image's user otherwise.
_USER = "${SWARM_UID:-10001}:${SWARM_GID:-10001}"


def _image_extras(context: str) -> dict[str, Any]:
    """``build:`` and ``user:`` of the service that builds the project's image."""
    # network host: the build's pip fetches build dependencies, and an engine started with
    # --bridge=none (deploy/container-engine.sh) has no default bridge for build containers
    return {"build": {"context": context, "dockerfile": "deploy/Dockerfile", "network": "host",
                      "args": {"BASE": "${SWARM_BASE:-" + DEFAULT_BASE + "}"}},
            "user": _USER}


def build_context(out_dir: Path) -> str:
    """The repository's root relative to ``out_dir`` (where this package is a checkout).

    Falls back to :data:`DEFAULT_CONTEXT` for an installed package, which has no Dockerfile.
    """
    import os

    root = Path(__file__).resolve().parents[2]
    if not (root / "deploy" / "Dockerfile").is_file():
        return DEFAULT_CONTEXT
    return os.path.relpath(root, Path(out_dir).resolve())


_HEADER = """\
# Generated by `swarm deploy compose {args}`; do not edit by hand
# (tests/test_deploy.py keeps the checked-in example in sync with the generator).
# Start the team from this folder (builds {image} from the checkout):  docker-compose up --build
# Where no registry answers, make a base image first (deploy/container-engine.sh base) and
# set SWARM_BASE=nsb-base:bookworm. Containers run as SWARM_UID:SWARM_GID (.env, written by
# the generator: the owner of ./runs and ./certs). The world-sim writes its run directory to
# ./runs and exits; `docker-compose down` ends the rest.
"""


def write_compose(out_dir: Path, *, robots: int, scenario: str = "S2", team: str = DEFAULT_TEAM,
                  secure: bool = False, router: str = "zenohd", mode: str = "lockstep",
                  host_network: bool = False, duration: float | None = None,
                  context: str = DEFAULT_CONTEXT, publish: str | None = None,
                  env_file: bool = True) -> ComposeFiles:
    """Write ``docker-compose.yml`` and ``router.json5`` to ``out_dir``; return their texts.

    Secure: also ``operator-router.json5`` (the operator's router, linked to the public one).

    With ``env_file`` it also writes ``.env`` (``SWARM_UID``/``SWARM_GID`` of this process,
    the container user; not part of the returned texts) and creates ``runs/``, so that the
    containers write the run directory as the user who generated the files.
    """
    doc = compose_document(robots=robots, scenario=scenario, team=team, secure=secure,
                           router=router, mode=mode, host_network=host_network,
                           duration=duration, context=context, publish=publish)
    args = f"--robots {robots} --scenario {scenario} --team {team}"
    args += " --secure" if secure else ""
    args += f" --router {router}" if router != "zenohd" else ""
    args += f" --mode {mode}" if mode != "lockstep" else ""
    args += " --host-network" if host_network else ""
    args += f" --duration {duration:g}" if duration is not None else ""
    args += f" --publish {publish}" if publish is not None else ""
    yaml = require("yaml", "deploy")
    files = ComposeFiles()
    files["docker-compose.yml"] = _HEADER.format(args=args, image=IMAGE) + yaml.safe_dump(
        doc, sort_keys=False, default_flow_style=None, width=100)
    rest = router == "zenohd" and not secure
    conf = router_config(robots=robots, team=team, secure=secure, rest=rest)
    if host_network:  # the host's loopback only; the REST plugin too
        conf["listen"]["endpoints"] = [f"{'tls' if secure else 'tcp'}/127.0.0.1:{ROUTER_PORT}"]
        if rest:
            conf["plugins"]["rest"]["http_port"] = f"127.0.0.1:{REST_PORT}"
    files["router.json5"] = json.dumps(conf, indent=2) + "\n"
    if secure:
        op = router_config(robots=robots, team=team, secure=True, rest=False, operator=True,
                           public="127.0.0.1" if host_network else "router")
        if host_network:
            op["listen"]["endpoints"] = [f"tls/127.0.0.1:{OPERATOR_PORT}"]
        files[f"{OPERATOR_ROUTER}.json5"] = json.dumps(op, indent=2) + "\n"
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (out / name).write_text(text)
    if env_file:
        import os

        (out / ".env").write_text(f"SWARM_UID={os.getuid()}\nSWARM_GID={os.getgid()}\n")
        (out / "runs").mkdir(exist_ok=True)
    return files
