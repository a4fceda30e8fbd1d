"""A TLS handshake flood from clients without a certificate, and the stop latency under it.

``HandshakeFlood`` opens TCP connections to a router's TLS port and starts a handshake
without a client certificate, at a set rate, on a few threads: every attempt fails at the
router (``CERTIFICATE_REQUIRED``). zenoh 1.10's TLS listener pauses its accept loop 100 ms
after each failed handshake (eclipse-zenoh/zenoh#2685), so about 10 failures a second are
enough to keep every new session out of that listener.

Run as a script, it measures how long ``swarm stop`` takes to reach every robot of a
secured real-time team, with and without a flood on the public port, through the public
port and through the operator listener (docs/security.md, "Handshake flood")::

    python tests/floodkit.py --robots 3 --repeat 3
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
from pathlib import Path

__all__ = ["HandshakeFlood", "timed_stop"]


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


def timed_stop(endpoint: str, team: str, robots: int, env: dict[str, str], *,
               release: bool = False, wait_s: float = 30.0) -> tuple[float, int, int]:
    """Run ``swarm stop`` as an operator; return (seconds, exit code, agents acknowledged).

    The time runs from the start of the process to its exit, once every agent's health
    report shows the stop (``--robots``), or ``wait_s`` later.
    """
    swarm = str(Path(sys.executable).parent / "swarm")
    argv = [swarm, "stop", "--connect", endpoint, "--team", team, "--robots", str(robots),
            "--wait-s", str(wait_s)]
    if release:
        argv.append("--release")
    t0 = time.monotonic()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=wait_s + 60,
                          env={**os.environ, **env}, check=False, stdin=subprocess.DEVNULL)
    elapsed = time.monotonic() - t0
    acked = 0
    for line in done.stdout.splitlines():
        if "acknowledged" in line:
            acked = int(line.split(":")[1].split()[0])
    return elapsed, done.returncode, acked


def _measure(robots: int, repeat: int, rate: float) -> dict[str, object]:
    from swarm_agent.bus import keys
    from swarm_agent.bus.security import TlsFiles, tls_env
    from swarm_agent.bus.session import LivelinessWatch, free_tcp_port, open_client
    from swarm_agent.deploy.certs import make_team_certs

    team = "flood"
    with tempfile.TemporaryDirectory(prefix="flood-") as tmp:
        certs = Path(tmp) / "certs"
        make_team_certs(certs, team=team, robots=robots)
        env = tls_env(TlsFiles.in_dir(certs, f"operator.{team}"))
        public, local = free_tcp_port(), free_tcp_port()
        swarm = str(Path(sys.executable).parent / "swarm")
        argv = [swarm, "run", "S2", "--robots", str(robots), "--mode", "realtime",
                "--duration", "3000", "--no-figures", "--quiet", "--team", team,
                "--cert-dir", str(certs), "--router-port", str(public),
                "--operator-port", str(local), "--out", str(Path(tmp) / "run")]
        run = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
        eps = {"public": f"tls/127.0.0.1:{public}", "operator": f"tls/127.0.0.1:{local}"}
        rows: list[dict[str, object]] = []
        try:
            os.environ.update(env)
            deadline = time.monotonic() + 180
            while True:  # the router is up once an operator session opens
                try:
                    with open_client(eps["operator"]) as s, \
                            LivelinessWatch(s, keys.alive_wildcard(team)) as w:
                        w.wait_for([keys.alive_key(team, "world", 0)],
                                   timeout=max(1.0, deadline - time.monotonic()))
                    break
                except Exception:
                    if time.monotonic() > deadline or run.poll() is not None:
                        raise
                    time.sleep(0.5)
            for flood in (False, True):
                for via in ("public", "operator"):
                    for _ in range(repeat):
                        fl = HandshakeFlood("127.0.0.1", public, rate=rate) if flood else None
                        if fl is not None:
                            fl.start()
                            time.sleep(3.0)  # let the backlog of failed handshakes build up
                        try:
                            s, rc, n = timed_stop(eps[via], team, robots, env)
                        finally:
                            if fl is not None:
                                fl.stop()
                        blocked = None
                        if fl is not None:  # how long the public port stays shut after it
                            t0 = time.monotonic()
                            while time.monotonic() - t0 < 120:
                                try:
                                    with open_client(eps["public"]):
                                        break
                                except Exception:
                                    continue
                            blocked = round(time.monotonic() - t0, 2)
                        rows.append({"flood": flood, "via": via, "stop_s": round(s, 2),
                                     "exit": rc, "acked": n, "public_blocked_after_s": blocked,
                                     "attempts": None if fl is None else fl.attempts})
                        timed_stop(eps["operator"], team, robots, env, release=True)
        finally:
            os.killpg(run.pid, 15)
            run.wait(timeout=30)
    return {"robots": robots, "rate_per_s": rate, "load": os.getloadavg(), "rows": rows}


def main() -> None:
    """Print the measurement as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--rate", type=float, default=40.0)
    a = ap.parse_args()
    print(json.dumps(_measure(a.robots, a.repeat, a.rate), indent=1))


if __name__ == "__main__":
    main()
