"""Seeded fault injection on received messages: loss, delay and jitter per channel.

A receiver wraps its subscriber callbacks with :meth:`FaultInjector.wrap`. Each message on
a channel is dropped with probability ``drop``; otherwise it is handed on after
``delay_ms`` plus a uniform jitter in ``[-jitter_ms, +jitter_ms]`` (never below 0), from one
scheduler thread, so messages may be reordered exactly as on a lossy, jittery link. The
random stream is ``numpy.random.default_rng(seed)`` per channel, so a run's fault pattern
depends only on the seed and the order of arrival.

Spec syntax (``--faults``)::

    CHANNEL:drop=P,delay_ms=D,jitter_ms=J[,seed=S][;CHANNEL:...]

``CHANNEL`` is a channel name (``state``, ``sensed``, ``shape``, ``roster``, ``stop``,
``cmd``, ``diag``) or ``*`` for every channel without its own entry. Example:
``*:drop=0.2,delay_ms=100,jitter_ms=50,seed=7``.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

__all__ = ["ChannelFaults", "FaultInjector", "parse_faults"]


@dataclass(frozen=True)
class ChannelFaults:
    """Faults of one channel: drop probability, mean delay and jitter (ms), seed."""

    drop: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name, lo, hi in (("drop", 0.0, 1.0), ("delay_ms", 0.0, 60_000.0),
                             ("jitter_ms", 0.0, 60_000.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"fault {name} must be in [{lo}, {hi}], got {v!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise ValueError(f"fault seed must be a non-negative integer, got {self.seed!r}")


_FIELDS = {"drop": float, "delay_ms": float, "jitter_ms": float, "seed": int}


def parse_faults(spec: str) -> dict[str, ChannelFaults]:
    """Parse a ``--faults`` spec (see the module doc).

    Raises
    ------
    ValueError
        With what is wrong and what is allowed.
    """
    out: dict[str, ChannelFaults] = {}
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        channel, sep, rest = part.partition(":")
        channel = channel.strip()
        if not sep or not channel or not (channel == "*" or channel.isidentifier()):
            raise ValueError(f"fault spec {part!r} must look like CHANNEL:drop=P,delay_ms=D,"
                             "jitter_ms=J[,seed=S] (CHANNEL a name or *)")
        kw: dict[str, Any] = {}
        for item in filter(None, (x.strip() for x in rest.split(","))):
            name, eq, value = item.partition("=")
            if not eq or name.strip() not in _FIELDS:
                raise ValueError(f"fault field {item!r} unknown; allowed: {', '.join(_FIELDS)}")
            try:
                kw[name.strip()] = _FIELDS[name.strip()](value)
            except ValueError:
                raise ValueError(f"fault field {item!r} needs a number") from None
        out[channel] = ChannelFaults(**kw)
    if not out:
        raise ValueError("empty fault spec; e.g. '*:drop=0.2,delay_ms=100,jitter_ms=50'")
    return out


class FaultInjector:
    """Apply per-channel faults to message callbacks (one scheduler thread, a daemon).

    Parameters
    ----------
    spec : dict of str to ChannelFaults
        Faults per channel (``"*"``: default).
    salt : int
        Mixed into every channel's seed (e.g. the robot id), so that receivers given the
        same spec draw different patterns.
    """

    def __init__(self, spec: dict[str, ChannelFaults], *, salt: int = 0) -> None:
        import numpy as np  # here, not at the top: an agent without faults runs without numpy

        self.spec = dict(spec)
        self._rng = {ch: np.random.default_rng([f.seed, salt]) for ch, f in self.spec.items()}
        self.dropped: dict[str, int] = {}
        self.delivered: dict[str, int] = {}
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="fault-injector", daemon=True)
        self._thread.start()

    def _faults(self, channel: str) -> tuple[ChannelFaults, np.random.Generator] | None:
        key = channel if channel in self.spec else "*" if "*" in self.spec else None
        return None if key is None else (self.spec[key], self._rng[key])

    def wrap(self, channel: str, deliver: Callable[[Any], None]) -> Callable[[Any], None]:
        """Return a callback that applies ``channel``'s faults before ``deliver``."""
        got = self._faults(channel)
        if got is None:
            return deliver
        faults, rng = got

        def cb(sample: Any) -> None:
            with self._cond:  # one lock: the rng draws stay in arrival order
                if rng.random() < faults.drop:
                    self.dropped[channel] = self.dropped.get(channel, 0) + 1
                    return
                delay = faults.delay_ms + faults.jitter_ms * (2.0 * rng.random() - 1.0)
                self.delivered[channel] = self.delivered.get(channel, 0) + 1
                if delay > 0.0:
                    heapq.heappush(self._heap, (time.monotonic() + delay / 1e3,
                                                next(self._order), lambda: deliver(sample)))
                    self._cond.notify()
                    return
            deliver(sample)

        return cb

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed and (not self._heap or self._heap[0][0] > time.monotonic()):
                    self._cond.wait(None if not self._heap else self._heap[0][0] - time.monotonic())
                if self._closed:
                    return
                _, _, fn = heapq.heappop(self._heap)
            fn()

    def close(self) -> None:
        """Stop the scheduler; messages still held are discarded."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=2.0)
