"""A TLS handshake flood from clients without a certificate, and the stop latency under it.

``HandshakeFlood`` opens TCP connections to a router's TLS port and starts a handshake
without a client certificate, at a set rate, on a few threads: every attempt fails at the
router (``CERTIFICATE_REQUIRED``). zenoh 1.10's TLS listener pauses its accept loop 100 ms
after each failed handshake (eclipse-zenoh/zenoh#2685), so about 10 failures a second are
enough to keep every new session out of that listener.

``SessionFill`` is the other attack on the public port: one valid robot certificate that
opens sessions until the router's table is full.

Run as a script, it measures how long ``swarm stop`` takes to reach every robot of a
secured real-time team, with no attack, a handshake flood and a session fill on the public
port, through the public port and through the operator's router (docs/security.md,
"The operator's router")::

    python tests/floodkit.py --robots 3 --repeat 3

``--refused-declarations N`` measures instead what refused declarations cost a router: a
secure public router (``python -m swarm_agent.router_cmd``, a process of its own) and a
client with robot-1's certificate that declares N liveliness tokens and then N publishers
that the access control refuses, in rounds of one session each; it prints the router's
resident memory (``VmRSS``) after each step (docs/security.md, "Refused declarations")::

    python tests/floodkit.py --refused-declarations 4000
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import ssl
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from prockit import end_run

__all__ = ["AckWatch", "HandshakeFlood", "SessionFill", "Stops", "environment",
           "start_secure_run", "timed_stop", "wait_team"]


class HandshakeFlood:
    """Failed TLS handshakes (no client certificate) on ``host:port``, ``rate`` per second.

    Parameters
    ----------
    host, port : str, int
        The router's public TLS listener.
    rate : float
        Attempts per second, in total.
    threads : int
        Attempts run on this many threads (each waits at most ``timeout_s`` for the router).
    timeout_s : float
        How long one attempt waits for the router's answer before it hangs up, s. A short
        wait is the cheap attack: the client sends its ClientHello and leaves, and the
        router still fails (and pauses on) that handshake when it gets to it.
    """

    def __init__(self, host: str, port: int, *, rate: float = 40.0, threads: int = 8,
                 timeout_s: float = 0.1) -> None:
        self.host, self.port, self.rate = host, port, rate
        self.threads, self.timeout_s = threads, timeout_s
        self.attempts = 0
        self.refused = 0  # the router answered with an alert or closed the link
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._workers: list[threading.Thread] = []
        self._ctx = ssl.create_default_context()
        self._ctx.check_hostname, self._ctx.verify_mode = False, ssl.CERT_NONE

    def _attempt(self) -> None:
        try:
            raw = socket.create_connection((self.host, self.port), timeout=1.0)
        except OSError:
            return
        raw.settimeout(self.timeout_s)
        refused = False
        tls: ssl.SSLSocket | None = None
        try:
            tls = self._ctx.wrap_socket(raw, server_hostname="router")
            tls.sendall(b"\x00" * 16)
            refused = tls.recv(1) == b""
        except (ssl.SSLError, OSError):
            refused = True  # CERTIFICATE_REQUIRED, a reset, or the attempt timed out
        finally:
            (tls or raw).close()
        with self._lock:
            self.refused += refused

    def _run(self, period: float) -> None:
        due = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                self.attempts += 1
            self._attempt()
            due += period
            self._stop.wait(max(0.0, due - time.monotonic()))

    def start(self) -> HandshakeFlood:
        """Start the threads."""
        period = self.threads / self.rate
        for i in range(self.threads):
            t = threading.Thread(target=self._run, args=(period,), name=f"flood-{i}", daemon=True)
            t.start()
            self._workers.append(t)
        return self

    def stop(self) -> None:
        """Stop and join the threads (each ends within ``timeout_s``)."""
        self._stop.set()
        for t in self._workers:
            t.join(timeout=2 * self.timeout_s + 2.0)
        self._workers.clear()

    def __enter__(self) -> HandshakeFlood:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class SessionFill:
    """A process that opens sessions on ``endpoint`` with one valid certificate until refused.

    What a stolen robot key can do: every handshake is valid, the access control lets the
    session up (it acts on messages only), and the sessions stay open, so the router's
    session table fills (zenoh 1.10: about 351 sessions, on all its listeners together).
    ``count`` is how many it holds once the router refused one (each open waits at most
    ``open_timeout_ms``). Leaving the block (or ``close``) kills the process: its sessions
    close with it.
    """

    def __init__(self, endpoint: str, cert_dir: Path, cn: str, *, limit: int = 2000,
                 open_timeout_ms: int = 2000, timeout_s: float = 120.0) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--fill", endpoint, "--cert-dir", str(cert_dir),
             "--cn", cn, "--limit", str(limit), "--open-timeout-ms", str(open_timeout_ms)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            text=True, start_new_session=True)
        self.count = -1
        self.seconds = float("nan")
        result: list[str] = []
        reader = threading.Thread(target=lambda: result.append(self.proc.stdout.readline()),
                                  daemon=True)
        reader.start()
        reader.join(timeout_s)
        line = result[0].split() if result else []
        if len(line) != 3 or line[0] != "full":
            self.close()
            raise RuntimeError(f"the session fill did not report within {timeout_s} s: {line}")
        self.count, self.seconds = int(line[1]), float(line[2])

    def close(self) -> None:
        """Kill the process (its sessions go with it) and reap it."""
        from prockit import stop_group

        stop_group(self.proc, grace=0)
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()

    def __enter__(self) -> SessionFill:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _fill(endpoint: str, cert_dir: Path, cn: str, limit: int, open_timeout_ms: int) -> None:
    """SessionFill's process: open sessions until refused, print ``full N SECONDS``, hold."""
    import zenoh

    from swarm_agent.bus.security import TlsFiles, secure_client_config

    files = TlsFiles.in_dir(cert_dir, cn)
    held = []
    t0 = time.monotonic()
    while len(held) < limit:
        conf = secure_client_config(endpoint, files)
        conf.insert_json5("transport/unicast/open_timeout", str(open_timeout_ms))
        try:
            held.append(zenoh.open(conf))
        except zenoh.ZError:
            break
    print(f"full {len(held)} {time.monotonic() - t0:.2f}", flush=True)
    sys.stdin.read()  # hold the sessions until killed (or stdin closes)


def opens(endpoint: str, files: Any, timeout_ms: int = 3000) -> bool:
    """Whether a new session with the TLS ``files`` opens on ``endpoint``."""
    import zenoh

    from swarm_agent.bus.security import secure_client_config

    conf = secure_client_config(endpoint, files)
    conf.insert_json5("transport/unicast/open_timeout", str(timeout_ms))
    try:
        zenoh.open(conf).close()
    except zenoh.ZError:
        return False
    return True


class Stops:
    """A robot's subscription to the team's stop, on its own session (``files``: its TLS)."""

    def __init__(self, endpoint: str, team: str, files: object) -> None:
        import zenoh

        from swarm_agent.bus import keys
        from swarm_agent.bus.security import secure_client_config

        self.got: list[tuple[float, Any]] = []
        self.cond = threading.Condition()
        self.session = zenoh.open(secure_client_config(endpoint, files))
        self.sub = self.session.declare_subscriber(keys.stop_key(team), self._on)

    def _on(self, sample: Any) -> None:
        from swarm_agent.bus import schema

        with self.cond:
            self.got.append((time.monotonic(), schema.decode_stop(sample.payload.to_bytes())))
            self.cond.notify_all()

    def wait(self, n: int, timeout: float) -> tuple[float, Any]:
        """The ``n``-th stop received (monotonic time, message); AssertionError after ``timeout``."""
        with self.cond:
            assert self.cond.wait_for(lambda: len(self.got) >= n, timeout), self.got
            return self.got[n - 1]

    def wait_reason(self, reason: str, timeout: float) -> float | None:
        """When the first stop with ``reason`` arrived (monotonic), or None after ``timeout``."""
        with self.cond:
            self.cond.wait_for(lambda: any(m.reason == reason for _, m in self.got), timeout)
            return next((t for t, m in self.got if m.reason == reason), None)

    def close(self) -> None:
        """Undeclare and close the session."""
        self.sub.undeclare()
        self.session.close()


@contextmanager
def environment(env: dict[str, str]) -> Iterator[None]:
    """Set ``env`` in this process's environment for the block (the TLS files of a role)."""
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def timed_stop(endpoint: str, team: str, robots: int, *, release: bool = False,
               wait_s: float = 30.0) -> tuple[float, int, str | None]:
    """Send the team's stop as ``swarm stop`` does; return (seconds, acknowledged, error).

    The time runs from the call, which opens a new session (a TLS handshake), to the
    health report of the last of ``robots`` agents that shows the stop, or to the error
    (no session within zenoh's 10 s open timeout). The interpreter's start-up of a
    ``swarm stop`` process is not in it. The TLS files come from the environment.
    """
    from swarm_agent.bus.client import send_stop
    from swarm_agent.bus.session import BusConnectError

    t0 = time.monotonic()
    try:
        acked = send_stop(endpoint, team, engaged=not release, reason="flood measurement",
                          wait_s=wait_s, expect=robots)
    except BusConnectError as exc:
        return time.monotonic() - t0, 0, str(exc)[:120]
    return time.monotonic() - t0, len(acked), None


def wait_team(endpoint: str, team: str, robots: int, *, timeout: float,
              alive: Callable[[], bool]) -> None:
    """Wait until the world-sim and every agent of ``team`` are alive behind ``endpoint``.

    The router may not listen yet: opening a session is retried (every 0.2 s) until
    ``timeout`` or until ``alive()`` turns False (the team's launcher ended).
    """
    from swarm_agent.bus import keys
    from swarm_agent.bus.session import BusConnectError, LivelinessWatch, open_client

    want = [keys.alive_key(team, "world", 0)] + [keys.alive_key(team, "agent", i)
                                                  for i in range(robots)]
    deadline = time.monotonic() + timeout
    while True:
        try:
            with open_client(endpoint) as s, LivelinessWatch(s, keys.alive_wildcard(team)) as w:
                w.wait_for(want, timeout=max(1.0, deadline - time.monotonic()),
                           abort=lambda: None if alive() else "the team's launcher ended")
            return
        except BusConnectError:
            if not alive() or time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def start_secure_run(certs: Path, team: str, robots: int, *, duration: float, out: Path,
                     logs: Path | None = None,
                     stderr: int = subprocess.DEVNULL) -> tuple[subprocess.Popen[bytes], int, int]:
    """``swarm run`` of a secured real-time team, in its own session; ``(proc, public, operator)``.

    ``public`` and ``operator`` are the two routers' TLS ports on 127.0.0.1 (the public one
    and the operator's). ``stderr``: where the run's errors go (``subprocess.PIPE`` to read
    them). End the run with :func:`prockit.end_run`.
    """
    from swarm_agent.bus.session import free_tcp_port

    public, local = free_tcp_port(), free_tcp_port()
    argv = [str(Path(sys.executable).parent / "swarm"), "run", "S2", "--robots", str(robots),
            "--mode", "realtime", "--duration", repr(duration), "--no-figures", "--quiet",
            "--team", team, "--cert-dir", str(certs), "--router-port", str(public),
            "--operator-port", str(local), "--out", str(out),
            *(["--logs", str(logs)] if logs is not None else [])]
    run = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                           stderr=stderr, start_new_session=True)
    return run, public, local


class AckWatch:
    """On an open session: each stop on the bus and each agent's health reports of it.

    Open it before an attack (on the operator's router): it holds its session throughout.
    """

    def __init__(self, endpoint: str, team: str, files: object) -> None:
        import zenoh

        from swarm_agent.bus import keys
        from swarm_agent.bus.security import secure_client_config

        self.team = team
        self.lock = threading.Lock()
        self.stops: list[tuple[float, bool]] = []
        self.reports: list[tuple[float, int, int | None]] = []
        self.session = zenoh.open(secure_client_config(endpoint, files))
        self.subs = [self.session.declare_subscriber(keys.stop_key(team), self._stop),
                     self.session.declare_subscriber(keys.robot_wildcard(team, "diag"),
                                                     self._diag)]

    def _stop(self, sample: Any) -> None:
        from swarm_agent.bus import schema

        msg = schema.decode_stop(sample.payload.to_bytes())
        with self.lock:
            self.stops.append((time.monotonic(), msg.engaged))

    def _diag(self, sample: Any) -> None:
        from swarm_agent.bus import schema

        h = schema.decode_health(sample.payload.to_bytes())
        if h.role == "agent":
            with self.lock:
                self.reports.append((time.monotonic(), h.id, h.counters.get("estop")))

    def first_acks(self, engaged: bool, since: float) -> dict[int, float]:
        """Each agent's first report of ``engaged`` after ``since``: monotonic time."""
        first: dict[int, float] = {}
        with self.lock:
            for t, i, e in self.reports:
                if t >= since and e == int(engaged) and i not in first:
                    first[i] = t
        return first

    def latency(self, engaged: bool, since: float) -> dict[int, float]:
        """Seconds from the first such stop on the bus after ``since`` to each agent's report.

        Every agent showed the other state before ``since``, so a report of this state
        after it is its acknowledgement; this session's two callbacks may run in either
        order, so a report seen a moment before the stop counts as 0 s.
        """
        with self.lock:
            t_stop = min(t for t, e in self.stops if e == engaged and t >= since)
        return {i: max(0.0, t - t_stop) for i, t in self.first_acks(engaged, since).items()}

    def close(self) -> None:
        """Undeclare and close the session."""
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def _measure(robots: int, repeat: int, rate: float) -> dict[str, object]:
    from swarm_agent.bus.security import TlsFiles, tls_env
    from swarm_agent.bus.session import BusConnectError, open_client
    from swarm_agent.deploy.certs import make_team_certs

    team = "flood"
    with tempfile.TemporaryDirectory(prefix="flood-") as tmp:
        certs = Path(tmp) / "certs"
        make_team_certs(certs, team=team, robots=robots)
        run, public, local = start_secure_run(certs, team, robots, duration=3000.0,
                                              out=Path(tmp) / "run")
        eps = {"public": f"tls/127.0.0.1:{public}", "operator": f"tls/127.0.0.1:{local}"}
        rows: list[dict[str, object]] = []
        files = TlsFiles.in_dir(certs, f"operator.{team}")
        acks = None
        try:
            with environment(tls_env(files)):
                wait_team(eps["operator"], team, robots, timeout=300.0,
                          alive=lambda: run.poll() is None)
                acks = AckWatch(eps["operator"], team, files)
                for attack in ("none", "handshake-flood", "session-fill"):
                    for via in ("public", "operator"):
                        for _ in range(repeat):
                            rows.append(_one_stop(attack, via, eps, certs, team, robots, rate,
                                                  public, acks, open_client, BusConnectError))
                            timed_stop(eps["operator"], team, robots, release=True)
        finally:
            if acks is not None:
                acks.close()
            end_run(run, grace=30.0)
    return {"robots": robots, "rate_per_s": rate, "load": os.getloadavg(), "rows": rows}


def _one_stop(attack: str, via: str, eps: dict[str, str], certs: Path, team: str, robots: int,
              rate: float, public: int, acks: AckWatch, open_client: Callable[..., Any],
              error: type[Exception]) -> dict[str, object]:
    """One stop through ``via`` under ``attack`` on the public port, and its figures."""
    held: HandshakeFlood | SessionFill | None = None
    extra: dict[str, object] = {}
    if attack == "handshake-flood":
        held = HandshakeFlood("127.0.0.1", public, rate=rate).start()
        time.sleep(3.0)  # the flood runs before the stop is sent
    elif attack == "session-fill":
        held = SessionFill(eps["public"], certs, f"robot-1.{team}")
        extra = {"sessions_held": held.count, "fill_s": held.seconds}
    t0 = time.monotonic()
    try:
        s, n, err = timed_stop(eps[via], team, robots)
    finally:
        if isinstance(held, HandshakeFlood):
            extra = {"attempts_per_s": round(held.attempts / (3.0 + time.monotonic() - t0), 1)}
        if held is not None:
            held.stop() if isinstance(held, HandshakeFlood) else held.close()
    first = acks.first_acks(True, t0)
    blocked = None
    if held is not None:  # how long the public port stays shut after the attack
        t1 = time.monotonic()
        while time.monotonic() - t1 < 180:
            try:
                with open_client(eps["public"]):
                    break
            except error:
                continue
        blocked = round(time.monotonic() - t1, 2)
    return {"attack": attack, "via": via, "acked": n, "error": err,
            "call_s": round(s, 2),
            "all_acked_s": round(max(first.values()) - t0, 3) if len(first) == robots else None,
            "public_shut_after_s": blocked, **extra}


def _refused_declarations(n: int, rounds: int = 3) -> dict[str, object]:
    """A router's resident memory, kB, around ``rounds`` sessions of ``n`` refused declarations.

    One router process per kind (tokens, publishers), so that neither reuses the other's
    freed memory; each round is a new session of robot-1's certificate, closed at its end.
    """
    import zenoh
    from prockit import ReadyProcess

    from swarm_agent.bus.security import TlsFiles, secure_client_config
    from swarm_agent.bus.session import free_tcp_port
    from swarm_agent.deploy.certs import make_team_certs

    out: dict[str, object] = {"declarations_per_round": n}
    with tempfile.TemporaryDirectory() as tmp:
        certs = Path(tmp)
        make_team_certs(certs, team="rd", robots=3)
        for kind in ("token", "publisher"):
            endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
            router = ReadyProcess([sys.executable, "-m", "swarm_agent.router_cmd", "--listen",
                                   endpoint, "--cert-dir", str(certs), "--team", "rd",
                                   "--robots", "3"], ready="router ready", timeout=60)

            def rss(pid: int = router.proc.pid) -> int:
                with open(f"/proc/{pid}/status") as fh:
                    return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS"))

            steps: list[str] = []
            try:
                time.sleep(1.0)
                steps.append(f"router alone {rss()} kB")
                for r in range(rounds):
                    s = zenoh.open(secure_client_config(endpoint,
                                                        TlsFiles.in_dir(certs, "robot-1.rd")))
                    time.sleep(1.0)
                    before = rss()
                    held = [s.liveliness().declare_token(f"swarm/rd/alive/agent/x{i}")
                            if kind == "token" else
                            s.declare_publisher(f"swarm/rd/robot/{i}/refused")
                            for i in range(n)]
                    time.sleep(2.0)
                    after = rss()
                    s.close()
                    time.sleep(2.0)
                    steps.append(f"round {r}: {len(held)} declared {after} kB "
                                 f"({(after - before) * 1024 / n:.0f} B each), "
                                 f"session closed {rss()} kB")
            finally:
                router.close()
            out[kind] = steps
    return out


def main() -> None:
    """Print the measurement as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--rate", type=float, default=40.0)
    ap.add_argument("--fill", metavar="ENDPOINT", help="be a SessionFill on this endpoint")
    ap.add_argument("--cert-dir", type=Path)
    ap.add_argument("--cn")
    ap.add_argument("--limit", type=int, default=2000)
    ap.add_argument("--open-timeout-ms", type=int, default=2000)
    ap.add_argument("--refused-declarations", type=int, metavar="N",
                    help="measure a router's memory around N refused declarations")
    a = ap.parse_args()
    if a.refused_declarations:
        print(json.dumps(_refused_declarations(a.refused_declarations), indent=1))
        return
    if a.fill:
        _fill(a.fill, a.cert_dir, a.cn, a.limit, a.open_timeout_ms)
        return
    print(json.dumps(_measure(a.robots, a.repeat, a.rate), indent=1))


if __name__ == "__main__":
    main()
