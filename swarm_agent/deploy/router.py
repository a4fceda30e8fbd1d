"""A stand-alone Zenoh router in Python (``swarm deploy router``), for sites without zenohd.

It opens a router session from a config (a JSON5 file, or listen/connect endpoints with the
open or the secure profile), prints one ``ready`` line with its zid and endpoints, and runs
until SIGTERM or Ctrl-C. Plugins (REST, storages) do not load in a Python router.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from swarm_agent.bus.security import TlsFiles, secure_router_config
from swarm_agent.bus.session import DEFAULT_LEASE_MS, validate_endpoint
from swarm_agent.deploy.certs import common_name

__all__ = ["open_router_config", "run_router"]


def open_router_config(listen: Sequence[str], connect: Sequence[str] = (),
                       *, lease_ms: int = DEFAULT_LEASE_MS) -> dict[str, Any]:
    """Config of an open-profile router: these endpoints, no scouting."""
    if not listen:
        raise ValueError("a router needs at least one --listen endpoint")
    return {"mode": "router",
            "listen": {"endpoints": [validate_endpoint(e) for e in listen]},
            "connect": {"endpoints": [validate_endpoint(e) for e in connect]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tx": {"lease": lease_ms}}}}


def build_config(*, config_file: Path | None, listen: Sequence[str], connect: Sequence[str],
                 cert_dir: Path | None, team: str, robots: int | None) -> zenoh.Config:
    """The router's config from the command line (file, or open, or secure profile)."""
    if config_file is not None:
        if listen or connect or cert_dir is not None:
            raise ValueError("give either --config or --listen/--connect/--cert-dir, not both")
        return zenoh.Config.from_file(str(config_file))
    if cert_dir is None:
        return zenoh.Config.from_json5(json.dumps(open_router_config(listen, connect)))
    if robots is None:
        raise ValueError("the secure profile needs --robots (the access control lists each robot)")
    files = TlsFiles.in_dir(cert_dir, common_name("router", team)).check()
    conf = secure_router_config(listen, files, team=team, robots=robots, connect=connect)
    return zenoh.Config.from_json5(json.dumps(conf))


def run_router(conf: zenoh.Config, *, stop: threading.Event | None = None) -> int:
    """Run a router with ``conf`` until ``stop`` is set (SIGTERM and SIGINT set it)."""
    stop = stop or threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    with zenoh.open(conf) as session:
        info = session.info
        print(f"ready zid={info.zid()} listen={conf.get_json('listen/endpoints')}",
              flush=True)
        while not stop.wait(0.5):
            pass
    print("router stopped", file=sys.stderr, flush=True)
    return 0
