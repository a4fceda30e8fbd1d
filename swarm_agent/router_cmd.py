"""``python -m swarm_agent.router_cmd``: a standalone Zenoh router on one endpoint.

The same router that ``swarm run`` embeds, in a process of its own, so that a team can
outlive (and a test can restart) its router. It runs until SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from swarm_agent.bus.session import DEFAULT_LEASE_MS, embedded_router, validate_endpoint


def main(argv: list[str] | None = None) -> int:
    """Parse ``--listen tcp/HOST:PORT`` and serve until signalled."""
    ap = argparse.ArgumentParser(prog="swarm-router", description=__doc__)
    ap.add_argument("--listen", required=True, help="endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--lease-ms", type=int, default=DEFAULT_LEASE_MS)
    args = ap.parse_args(argv)
    try:
        endpoint = validate_endpoint(args.listen)
        host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
        stop = threading.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
        with embedded_router(host=host, port=int(port), lease_ms=args.lease_ms) as router:
            print(f"router ready on {router.endpoint}", flush=True)
            stop.wait()
    except (ValueError, RuntimeError) as exc:
        print(f"swarm-router: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
