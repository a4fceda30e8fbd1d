"""The floor of a lockstep tick: N bare agent processes over zenoh, no controller.

``python -m swarm_agent.bench.tick_floor --robots 21 --ticks 300 state bundle state bundle``
runs, for each layout named (alternating, so that both see the same load), one router and
one publisher in this process and ``--robots`` agent processes that do nothing but what a
tick's messages need: decode the states with the real decoder (``schema.decode_state``) and
put a fixed command. Layouts:

- ``state``: the present protocol, each robot's state on its own key; an agent subscribes to
  its own and its two ring neighbours' keys and answers once it holds all three (3 messages
  into each agent, 63 deliveries from the router at 21 robots);
- ``bundle``: one message per agent per tick on a key of its own, the three states inside
  (a msgpack array of the three encoded states): 1 message into each agent, 21 deliveries.

It prints one JSON line per layout: tick p50, wall time per tick, and the CPU per tick of
all agents together and of this process (router and publisher), from ``/proc``, over the
timed ticks after 20 untimed ones. What it tells: the CPU an agent process costs per tick
before any control work, and whether fewer messages per agent lower it.

The agents take their messages as the real agent does
(:func:`~swarm_agent.bus.session.direct_callback`: zenoh's thread keeps its Python thread
state); with ``--plain-every K`` every K-th agent uses zenoh's plain callback instead, and the
line adds ``agent_cpu_ms_per_tick_plain`` and ``_kept``: the two in the same ticks.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["main"]

_TEAM = "tick-floor"
_WARM = 20


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100.0  # utime, stime at USER_HZ = 100


def _key(i: int, channel: str) -> str:
    return f"{_TEAM}/robot/{i}/{channel}"


def _agent(endpoint: str, i: int, n: int, layout: str, plain: bool = False) -> None:
    """One agent: answer each tick once its states are in; ends when stdin closes.

    Its callbacks are the agent's (:func:`~swarm_agent.bus.session.direct_callback`), or
    with ``plain`` a bare ``zenoh.handlers.Callback(..., indirect=False)``.
    """
    from swarm_agent.bus.session import direct_callback, open_client, use_lean_runtime

    use_lean_runtime()
    import msgpack
    import zenoh

    from swarm_agent.bus import schema

    cmd = schema.encode_cmd(schema.CmdMsg(i, 1, 0.05, 1.0, (0.1, 0.1), 0, None, "ab", 1))
    ring = sorted({(i - 1) % n, i, (i + 1) % n})
    with open_client(endpoint) as session:
        pub = session.declare_publisher(_key(i, "cmd"))
        lock = threading.Lock()
        held: dict[int, Any] = {}

        def on_state(sample: zenoh.Sample) -> None:
            with lock:
                msg = schema.decode_state(sample.payload.to_bytes())
                held[msg.id] = msg
                if len(held) == len(ring):
                    held.clear()
                    pub.put(cmd)

        def on_bundle(sample: zenoh.Sample) -> None:
            with lock:
                for part in msgpack.unpackb(sample.payload.to_bytes()):
                    schema.decode_state(part)
                pub.put(cmd)

        def handler(fn: Any) -> Any:
            return zenoh.handlers.Callback(fn, indirect=False) if plain else direct_callback(fn)

        if layout == "state":
            subs = [session.declare_subscriber(_key(j, "state"), handler(on_state))
                    for j in ring]
        else:
            subs = [session.declare_subscriber(_key(i, "bundle"), handler(on_bundle))]
        token = session.liveliness().declare_token(f"{_TEAM}/alive/{i}")
        sys.stdin.read()  # the parent closes it at the end
        token.undeclare()
        for sub in subs:
            sub.undeclare()


def measure(layout: str, *, robots: int, ticks: int, plain_every: int = 0) -> dict[str, Any]:
    """Run one layout (``state`` or ``bundle``) and return its figures.

    With ``plain_every`` k > 0, every k-th agent (``i % k == 0``) takes its messages with a
    bare zenoh callback instead of the agent's :func:`direct_callback`, and the agents' CPU
    is reported per group as well: an A/B of the two in the same ticks.
    """
    from swarm_agent.bus.session import LivelinessWatch, embedded_router, open_client, use_lean_runtime

    use_lean_runtime()
    import msgpack
    import zenoh

    from swarm_agent.bus import schema

    n = robots
    with embedded_router() as router:
        procs = [subprocess.Popen([sys.executable, "-m", "swarm_agent.bench.tick_floor",
                                   "--agent", router.endpoint, str(i), str(n), layout,
                                   str(int(_plain(i, plain_every)))],
                                  stdin=subprocess.PIPE, start_new_session=True)
                 for i in range(n)]
        try:
            watch = LivelinessWatch(router.session, f"{_TEAM}/alive/**")
            watch.wait_for([f"{_TEAM}/alive/{i}" for i in range(n)], timeout=60.0 + 2.0 * n)
            watch.close()
            with open_client(router.endpoint) as session:
                cond = threading.Condition()
                answered = [0]

                def on_cmd(sample: zenoh.Sample) -> None:
                    schema.decode_cmd(sample.payload.to_bytes())
                    with cond:
                        answered[0] += 1
                        if answered[0] >= n:
                            cond.notify_all()

                sub = session.declare_subscriber(f"{_TEAM}/robot/*/cmd",
                                                 zenoh.handlers.Callback(on_cmd, indirect=False))
                channel = "state" if layout == "state" else "bundle"
                pubs = [session.declare_publisher(_key(i, channel)) for i in range(n)]

                def tick(k: int) -> None:
                    states = [schema.encode_state(schema.StateMsg(
                        i, k, 0.05 * k, 1.0, (1.0 * i, 2.0, 0.3), (0.1, 0.1), 0.3,
                        schema.Reading((1.0, 1.0), 5.0), "floor", k)) for i in range(n)]
                    with cond:
                        answered[0] = 0
                    for i in range(n):
                        pubs[i].put(states[i] if layout == "state" else msgpack.packb(
                            [states[(i - 1) % n], states[i], states[(i + 1) % n]]))
                    with cond:
                        while answered[0] < n:
                            if not cond.wait(10.0):
                                raise TimeoutError(f"tick {k}: {answered[0]} of {n} answers")

                # the first ticks wait for the subscriptions to reach the router, bounded
                deadline = time.monotonic() + 30.0
                while True:
                    try:
                        tick(0)
                        break
                    except TimeoutError:
                        if time.monotonic() > deadline:
                            raise
                for k in range(1, _WARM):
                    tick(k)
                me = os.getpid()
                c0 = {p.pid: _cpu_s(p.pid) for p in procs}
                m0, t0 = _cpu_s(me), time.perf_counter()
                lat = []
                for k in range(_WARM, _WARM + ticks):
                    a = time.perf_counter()
                    tick(k)
                    lat.append(time.perf_counter() - a)
                wall = time.perf_counter() - t0
                used = {i: _cpu_s(p.pid) - c0[p.pid] for i, p in enumerate(procs)}
                agents = sum(used.values())
                mine = _cpu_s(me) - m0
                sub.undeclare()
        finally:
            for p in procs:
                if p.stdin is not None:
                    p.stdin.close()
            for p in procs:
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=20)
    lat.sort()
    return {"layout": layout, "robots": n, "ticks": ticks,
            "tick_ms_p50": round(lat[len(lat) // 2] * 1e3, 3),
            "wall_ms_per_tick": round(wall / ticks * 1e3, 3),
            "agents_cpu_ms_per_tick": round(agents / ticks * 1e3, 3),
            "agent_cpu_ms_per_tick": round(agents / ticks / n * 1e3, 3),
            "router_and_publisher_cpu_ms_per_tick": round(mine / ticks * 1e3, 3),
            **_groups(used, ticks, plain_every),
            "loadavg": round(os.getloadavg()[0], 2)}


def _plain(i: int, every: int) -> bool:
    return every > 0 and i % every == 0


def _groups(used: dict[int, float], ticks: int, every: int) -> dict[str, float]:
    """Per-agent CPU per tick of the plain-callback and the kept-state agents (A/B)."""
    if every <= 0:
        return {}
    out = {}
    for name, plain in (("plain", True), ("kept", False)):
        group = [v for i, v in used.items() if _plain(i, every) == plain]
        if group:
            out[f"agent_cpu_ms_per_tick_{name}"] = round(sum(group) / len(group) / ticks * 1e3,
                                                         3)
    return out


def main(argv: list[str] | None = None) -> None:
    """Command line (see the module's docstring)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--agent"]:
        _agent(argv[1], int(argv[2]), int(argv[3]), argv[4], argv[5] == "1")
        return
    ap = argparse.ArgumentParser(prog="python -m swarm_agent.bench.tick_floor",
                                 description=(__doc__ or "").splitlines()[0])
    ap.add_argument("layouts", nargs="+", choices=("state", "bundle"))
    ap.add_argument("--robots", type=int, default=21)
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--plain-every", type=int, default=0, metavar="K",
                    help="A/B: every K-th agent uses a bare zenoh callback (0: none)")
    a = ap.parse_args(argv)
    if a.robots < 2 or a.ticks < 1 or a.plain_every < 0:
        ap.error("--robots must be at least 2, --ticks at least 1, --plain-every at least 0")
    for layout in a.layouts:
        print(json.dumps(measure(layout, robots=a.robots, ticks=a.ticks,
                                 plain_every=a.plain_every)), flush=True)


if __name__ == "__main__":
    main()
