"""A bare zenoh-python robot process: the transport's floor under an agent at 10 Hz.

``python -m swarm_agent.bench.bare_agent ENDPOINT TEAM ID ROBOTS [RATE_HZ]`` opens a
client session exactly as an agent does (:func:`~swarm_agent.bus.session.open_client` with
the lean runtime), subscribes ring channels to the three state keys an agent reads (its
own and its two ring neighbours'), declares the agent's liveliness token, and then, at
``RATE_HZ`` (10), empties the rings and puts one fixed, valid command (zero wheel speeds)
on its ``cmd`` key (a plain publisher, as the agent's). Nothing is decoded, nothing is
computed, no health report: what is left is what any robot process on this bus pays for its
messages.
``python -m swarm_agent.bench.agent_cost --bare N`` runs ``N`` of them beside the agents
and reports them under ``"bare"``. Ends on SIGTERM.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

__all__ = ["main"]


def main(argv: list[str] | None = None) -> None:
    """Run one bare robot process until SIGTERM (see the module's docstring)."""
    args = sys.argv[1:] if argv is None else argv
    endpoint, team, rid, n = args[0], args[1], int(args[2]), int(args[3])
    rate = float(args[4]) if len(args) > 4 else 10.0
    from swarm_agent.bus.session import open_client, use_lean_runtime

    use_lean_runtime()
    import zenoh

    from swarm_agent.bus import keys, schema

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    cmd = schema.encode_cmd(schema.CmdMsg(rid, 0, 0.0, time.time(), (0.0, 0.0), 0, None))
    ring = sorted({(rid - 1) % n, rid, (rid + 1) % n})
    with open_client(endpoint) as session:
        subs = [session.declare_subscriber(keys.robot_key(team, j, "state"),
                                           zenoh.handlers.RingChannel(64)) for j in ring]
        pub = session.declare_publisher(keys.robot_key(team, rid, "cmd"))
        token = session.liveliness().declare_token(keys.alive_key(team, "agent", rid))
        period = 1.0 / rate
        next_cycle = time.monotonic()
        while not stop.is_set():
            left = next_cycle - time.monotonic()
            if left > 0.0:
                stop.wait(left)
            for sub in subs:
                while sub.try_recv() is not None:
                    pass
            pub.put(cmd)
            next_cycle += period
        token.undeclare()


if __name__ == "__main__":
    main()
