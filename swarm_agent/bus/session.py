"""Zenoh sessions of the swarm: client configs, an embedded router, liveliness waits.

Every process connects to one router in client mode (the router's access control only
sees routed traffic), with multicast scouting off and a short transport lease so that a
frozen process's liveliness token disappears in about a second. A session does not
survive ``fork``: start processes with ``subprocess`` (exec), never fork one that holds a
session.
"""

from __future__ import annotations

import ctypes
import json
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

import zenoh

from .keys import parse_alive_key
from .link import (
    DEFAULT_LEASE_MS,
    Router,
    free_tcp_port,
    no_scouting,
    router_on_port,
    validate_endpoint,
)
from .security import secure_client_config, tls_from_env

__all__ = [
    "DEFAULT_LEASE_MS",
    "BusConnectError",
    "LivelinessWatch",
    "Router",
    "client_config",
    "direct_callback",
    "embedded_router",
    "free_tcp_port",
    "open_client",
    "router_config",
    "router_on_port",
    "use_lean_runtime",
    "validate_endpoint",
]

#: zenoh runtime of a lean client (``ZENOH_RUNTIME``, RON syntax, read once per process when
#: zenoh starts its runtimes): every runtime is handed over to one ``app`` runtime with one
#: worker thread. An agent then runs 4 zenoh threads instead of 8 and spends about a quarter
#: less CPU per received message (docs/benchmarks.md, "Distributed").
LEAN_RUNTIME = ("(app: (worker_threads: 1), acc: (handover: app), tx: (handover: app), "
                "rx: (handover: app), net: (handover: app))")

#: Client reconnection back-off after the router is lost, ms (zenoh's default: 1000 to 4000).
#: Clients reconnect on their own and zenoh re-declares their subscribers and tokens.
RECONNECT_RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}


def use_lean_runtime() -> bool:
    """Select :data:`LEAN_RUNTIME` for this process unless ``ZENOH_RUNTIME`` is already set.

    Must run before the process opens its first session (zenoh reads the variable once).
    Returns True if it set the variable.
    """
    if os.environ.get("ZENOH_RUNTIME"):
        return False
    os.environ["ZENOH_RUNTIME"] = LEAN_RUNTIME
    return True


#: Ids (``threading.get_ident``) of the threads whose Python thread state :func:`direct_callback` keeps.
_KEPT: set[int] = set()


def _keep_thread_state() -> None:
    """Keep the calling (zenoh) thread's Python thread state for the life of the process.

    zenoh-python enters Python from its own threads with ``PyGILState_Ensure`` and leaves
    with ``PyGILState_Release``; on a thread that Python did not start, that creates a
    thread state for each callback and deletes it after, and the state's first frame maps
    a fresh 16 KiB data stack (an ``mmap``, its page faults and a ``munmap`` a callback:
    3 of each per agent and tick in lockstep, 21 in the world-sim; docs/benchmarks.md).
    One ``PyGILState_Ensure`` that is never released keeps the state, so later callbacks
    of the thread reuse it. Call with the GIL held, on the thread to keep.
    """
    ctypes.pythonapi.PyGILState_Ensure()
    _KEPT.add(threading.get_ident())


def direct_callback(fn: Callable[[Any], None]) -> zenoh.handlers.Callback[Any]:
    """``zenoh.handlers.Callback(fn, indirect=False)`` that keeps its thread's Python state.

    ``fn`` runs in zenoh's receiving thread (no Python thread, no queue hop); the first
    call on each of zenoh's threads keeps that thread's Python thread state
    (:func:`_keep_thread_state`). Use it only in a process that closes its sessions before
    the interpreter exits (a callback after the interpreter's finalisation would find its
    kept state gone).
    """
    def run(item: Any) -> None:
        if threading.get_ident() not in _KEPT:
            _keep_thread_state()
        fn(item)
    return zenoh.handlers.Callback(run, indirect=False)


def _common(lease_ms: int) -> dict[str, Any]:
    return {**no_scouting(lease_ms), "transport": {"link": {"tx": {"lease": lease_ms}}}}


def client_config(endpoint: str, *, lease_ms: int = DEFAULT_LEASE_MS) -> zenoh.Config:
    """Config of a client session connecting to one router.

    Parameters
    ----------
    endpoint : str
        The router's locator, e.g. ``tcp/127.0.0.1:7447``.
    lease_ms : int
        Transport lease, ms.

    Returns
    -------
    zenoh.Config
        Client mode, multicast scouting off.
    """
    conf = {"mode": "client", "connect": {"endpoints": [validate_endpoint(endpoint)],
                                          "retry": RECONNECT_RETRY},
            **_common(lease_ms)}
    return zenoh.Config.from_json5(json.dumps(conf))


def router_config(listen: str, *, lease_ms: int = DEFAULT_LEASE_MS) -> zenoh.Config:
    """Config of a router session listening on ``listen`` (admin space readable).

    The admin space (``@/{zid}/router/subscriber/**``) lets tests and operators check
    which key expressions each client subscribed to.
    """
    conf = {"mode": "router", "listen": {"endpoints": [validate_endpoint(listen)]},
            "adminspace": {"enabled": True, "permissions": {"read": True, "write": False}},
            **_common(lease_ms)}
    return zenoh.Config.from_json5(json.dumps(conf))


class BusConnectError(RuntimeError):
    """The router at an endpoint could not be reached."""


@contextmanager
def open_client(endpoint: str, *, lease_ms: int = DEFAULT_LEASE_MS) -> Iterator[zenoh.Session]:
    """Open a client session to ``endpoint``; closed on exit.

    With ``SWARM_TLS_CA``, ``SWARM_TLS_CERT`` and ``SWARM_TLS_KEY`` set, the session uses
    the secure profile (mutual TLS, ``tls/`` endpoint; :mod:`swarm_agent.bus.security`).

    Raises
    ------
    BusConnectError
        If no router answers at ``endpoint`` or the TLS files are unusable.
    """
    try:
        files = tls_from_env()
    except ValueError as exc:
        raise BusConnectError(str(exc)) from None
    if files is None:
        conf = client_config(endpoint, lease_ms=lease_ms)
    else:
        try:
            conf = secure_client_config(endpoint, files, lease_ms=lease_ms)
        except (ValueError, OSError) as exc:
            raise BusConnectError(f"secure profile, {endpoint}: {exc}") from None
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise BusConnectError(f"cannot reach a Zenoh router at {endpoint} "
                              f"({str(exc).split(' at ')[0]}); is it running?") from None
    with session:
        yield session


@contextmanager
def embedded_router(
    *, host: str = "127.0.0.1", port: int | None = None, lease_ms: int = DEFAULT_LEASE_MS
) -> Iterator[Router]:
    """Run a zenoh router inside this process for the duration of the block.

    Parameters
    ----------
    host : str
        Address to listen on; loopback by default (no outside service).
    port : int, optional
        TCP port; a free one by default (retried a few times if another process wins it).
    lease_ms : int
        Transport lease, ms.

    Yields
    ------
    Router
        The session and ``tcp/{host}:{port}``.
    """
    with router_on_port(lambda ep: router_config(ep, lease_ms=lease_ms), scheme="tcp",
                        host=host, port=port, what="an embedded zenoh router") as router:
        yield router


class LivelinessWatch:
    """Track the liveliness tokens of one team, with blocking waits.

    Parameters
    ----------
    session : zenoh.Session
        Any session of the team.
    key_expr : str
        Tokens to watch, e.g. ``swarm/alpha/alive/**``.
    on_change : callable, optional
        Called as ``on_change(key, alive)`` from zenoh's thread on every change.
    """

    def __init__(self, session: zenoh.Session, key_expr: str,
                 *, on_change: Callable[[str, bool], None] | None = None) -> None:
        self._cond = threading.Condition()
        self._alive: set[str] = set()
        self._on_change = on_change
        self._sub = session.liveliness().declare_subscriber(key_expr, self._cb, history=True)

    def _cb(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        up = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            (self._alive.add if up else self._alive.discard)(key)
            self._cond.notify_all()
        if self._on_change is not None:
            self._on_change(key, up)

    def alive(self) -> set[str]:
        """Keys whose tokens are currently declared."""
        with self._cond:
            return set(self._alive)

    def ids(self, role: str) -> set[str]:
        """Ids of the live tokens of ``role``."""
        out = set()
        for key in self.alive():
            parts = parse_alive_key(key)
            if parts is not None and parts[1] == role:
                out.add(parts[2])
        return out

    def wait_for(self, keys: Iterable[str], *, timeout: float,
                 abort: Callable[[], str | None] | None = None) -> None:
        """Block until every key in ``keys`` is alive.

        Parameters
        ----------
        keys : iterable of str
            Liveliness keys.
        timeout : float
            Bound on the wait, s.
        abort : callable, optional
            Polled about every 0.1 s; a non-None return aborts the wait with that reason.

        Raises
        ------
        TimeoutError
            If some keys are still missing at the deadline (the message lists them).
        RuntimeError
            If ``abort`` returned a reason.
        """
        want = set(keys)
        deadline = time.monotonic() + timeout
        with self._cond:
            while not want <= self._alive:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    missing = sorted(want - self._alive)
                    raise TimeoutError(f"liveliness tokens missing after {timeout} s: {missing}")
                self._cond.wait(min(left, 0.1))
                reason = abort() if abort is not None else None
                if reason is not None:
                    raise RuntimeError(reason)

    def close(self) -> None:
        """Undeclare the subscriber."""
        self._sub.undeclare()

    def __enter__(self) -> LivelinessWatch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
