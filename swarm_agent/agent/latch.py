"""The agent's input latch: which state and sensed data the controller may use (pure).

The latch holds the newest valid data of this robot (its own state and sensed reading) and
of its two ring neighbours, and decides what a control step may use:

- **identity**: a message counts for the robot its key names (canonical id); a body that
  names another robot is dropped and counted under its key;
- **ordering**: per key, an older tick than the one held is a reordered message and is
  dropped (``counters.reordered``), unless the held data is stale: then the sender has
  restarted (a new run counting from tick 0) and the new data is taken;
- **lockstep**: :meth:`InputLatch.complete` gives the inputs of the own tick ``k`` once
  both neighbours' states and the sensed reading for ``k`` are held;
- **freshness** (real time): :meth:`InputLatch.fresh` drops data older than ``stale_s``
  by receipt (``stale_*``) or by the world's clock (``lagging_*``; a delayed link);
- **conflicting publishers**: two live sources on one key are counted
  (:class:`~swarm_agent.bus.inbound.SourceWatch`) as ``conflicts`` and ``conflict/{key}``.

No zenoh, no clock, no threads: the caller passes every receive time, so the tests are
plain calls (tests/test_agent_latch.py). :mod:`swarm_agent.agent.node` moves the bytes.
"""

from __future__ import annotations

import logging
from typing import Any, NamedTuple

from swarm_agent.bus import DropCounter, keys, schema
from swarm_agent.bus.inbound import SourceWatch, decode_from, decode_robot, source_of

__all__ = ["MAX_CONFLICT_KEYS", "Held", "InputLatch", "Inputs", "control_args"]

_log = logging.getLogger("swarm_agent.agent")

#: Keys whose conflicts an agent names in its health counters (``conflict/robot/2/state``).
MAX_CONFLICT_KEYS = 4


class Held(NamedTuple):
    """A decoded message and the time it was received (monotonic clock, s)."""

    msg: Any
    recv: float


class Inputs(NamedTuple):
    """What one control step may use.

    ``args`` are the arguments of :func:`swarm_agent.core.control_step_one` (None: the own
    state is stale, command zero wheel speeds); ``t`` and ``k`` stamp the command.
    """

    k: int
    t: float
    args: tuple[Any, ...] | None


def control_args(own: schema.StateMsg, prev: schema.StateMsg | None, nxt: schema.StateMsg | None,
                 sensed: schema.SensedMsg | None) -> tuple[Any, ...]:
    """The arguments of :func:`control_step_one` from bus messages.

    A missing (None) neighbour is passed as absent; a missing or empty sensed message as no
    obstacle (nothing in range).
    """
    return (own.q, own.wheels, own.phi,
            None if prev is None else (prev.q, prev.phi),
            None if nxt is None else (nxt.q, nxt.phi),
            None if sensed is None else sensed.obstacle)


class InputLatch:
    """Latest valid inputs of one robot's controller.

    Parameters
    ----------
    robot_id : int
        This robot.
    neighbours : tuple of int
        Its ring neighbours ``(prev, next)``.
    stale_s : float
        Age beyond which held data is stale, s.
    drops : DropCounter, optional
        Where rejected messages are counted (a new one if not given).
    counters : dict, optional
        Where the latch's counters go (shared with the node's health report).
    """

    def __init__(self, robot_id: int, neighbours: tuple[int, int], *, stale_s: float,
                 drops: DropCounter | None = None,
                 counters: dict[str, int] | None = None) -> None:
        self.robot_id = robot_id
        self.neighbours = neighbours
        self.stale_s = stale_s
        self.drops = drops if drops is not None else DropCounter(_log)
        self.counters = counters if counters is not None else {}
        for name in ("stale_own", "stale_prev", "stale_next", "lagging_prev", "lagging_next",
                     "reordered", "conflicts"):
            self.counters.setdefault(name, 0)
        self.sources = SourceWatch(_log, window_s=max(2.0, 4 * stale_s))
        self.own: Held | None = None
        self.prev: Held | None = None
        self.next: Held | None = None
        self.sensed: Held | None = None

    # ------------------------------------------------------------------ receipt
    def receive(self, key: str, payload: bytes, recv: float) -> bool:
        """Decode and hold one state or sensed message; True if it is this robot's state.

        A message that fails its schema, or whose body names another robot than its key,
        is dropped and counted (:func:`~swarm_agent.bus.inbound.decode_robot`).
        """
        parts = keys.parse_robot_key(key)
        if parts is None:  # counted as decode_robot counts it
            decode_robot(key, payload, self.drops)
            return False
        _, rid, channel = parts
        return self.receive_from(rid, channel, source_of(rid, channel), payload, recv)

    def receive_from(self, rid: int, channel: str, source: str, payload: bytes,
                     recv: float) -> bool:
        """:meth:`receive` for a key parsed once, at subscription (``source``: its name)."""
        if channel not in ("state", "sensed"):
            self.drops.reject(channel, f"an agent takes no {channel} message", source=source)
            return False
        msg = decode_from(rid, channel, payload, self.drops, source)
        if msg is None:
            return False
        self._watch(source, msg, recv)
        return self.offer(rid, channel, msg, recv)

    def receive_newest(self, rid: int, channel: str, source: str, payloads: list[bytes],
                       recv: float) -> int:
        """:meth:`receive_from` for the messages of one key that waited together, oldest first.

        The newest valid one supersedes every older one of its key, so they are tried newest
        first and the older ones after the first valid one are not decoded (neither held nor
        checked nor counted). An invalid one is dropped and counted, and the next older one
        is tried. Returns how many were decoded.
        """
        if channel not in ("state", "sensed"):
            self.drops.reject(channel, f"an agent takes no {channel} message", source=source)
            return 0
        decoded = 0
        for payload in reversed(payloads):
            decoded += 1
            msg = decode_from(rid, channel, payload, self.drops, source)
            if msg is not None:
                self._watch(source, msg, recv)
                self.offer(rid, channel, msg, recv)
                break
        return decoded

    def _watch(self, source: str, msg: Any, recv: float) -> None:
        src = getattr(msg, "src", None)
        if not self.sources.observe(source, src, getattr(msg, "seq", None), recv, msg.k):
            return
        self.counters["conflicts"] += 1
        name = f"conflict/{source}"
        named = sum(1 for c in self.counters if c.startswith("conflict/"))
        if name in self.counters or named < MAX_CONFLICT_KEYS:
            self.counters[name] = self.sources.conflicts[source]

    def offer(self, rid: int, channel: str, msg: Any, recv: float) -> bool:
        """Hold a decoded message of robot ``rid``; True if it is this robot's state."""
        held = Held(msg, recv)
        if channel == "sensed":
            if rid == self.robot_id and not self._older(self.sensed, held):
                self.sensed = held
            return False
        if rid == self.robot_id and self._older(self.own, held):
            return False
        # a lone robot is its own neighbour (Roster.neighbours): its state fills the links
        if rid == self.neighbours[0] and not self._older(self.prev, held):
            self.prev = held
        if rid == self.neighbours[1] and not self._older(self.next, held):
            self.next = held
        if rid != self.robot_id:
            return False
        self.own = held
        if msg.sensed is not None:  # the reading rides in the state: no sensed message
            self.sensed = Held(schema.SensedMsg(msg.id, msg.k, msg.t, msg.stamp, *msg.sensed),
                               recv)
        return True

    def _older(self, held: Held | None, new: Held) -> bool:
        """True if ``new`` is older than the fresh data already held (a reordered message)."""
        if held is None or new.msg.k >= held.msg.k or new.msg.id != held.msg.id:
            return False
        if new.recv - held.recv > self.stale_s:  # the held data is stale: a restarted sender
            return False
        self.counters["reordered"] += 1
        return True

    def relink(self, neighbours: tuple[int, int]) -> None:
        """New ring neighbours: forget the old ones' data (never mixed into a new link)."""
        self.neighbours = neighbours
        self.prev = self.next = None

    # ------------------------------------------------------------------ use
    def complete(self) -> Inputs | None:
        """Lockstep: the inputs of the own tick, once every one of them is held."""
        own = self.own
        if own is None:
            return None
        k = own.msg.k
        parts = (self.prev, self.next, self.sensed)
        if any(p is None or p.msg.k != k for p in parts):
            return None
        assert self.prev is not None
        assert self.next is not None
        assert self.sensed is not None
        return Inputs(k, own.msg.t, control_args(own.msg, self.prev.msg, self.next.msg,
                                                 self.sensed.msg))

    def fresh(self, now: float) -> Inputs | None:
        """Real time: the inputs at ``now``, without stale data (None: no own state yet).

        A stale own state gives ``args`` None (zero wheel speeds); a stale or lagging
        neighbour is passed as absent, a stale sensed reading as nothing in range.
        """
        own = self.own
        if own is None:
            return None
        stale = self.stale_s
        if now - own.recv > stale:
            self.counters["stale_own"] += 1
            return Inputs(own.msg.k, own.msg.t, None)

        def usable(h: Held | None, name: str) -> Any:
            if h is None or now - h.recv > stale:
                self.counters["stale_" + name] += 1
                return None
            if own.msg.t - h.msg.t > stale:
                # arrived recently but describes the past (a delayed link): still stale
                self.counters["lagging_" + name] += 1
                return None
            return h.msg

        prev, nxt = usable(self.prev, "prev"), usable(self.next, "next")
        sensed = self.sensed.msg if self.sensed and now - self.sensed.recv <= stale else None
        if sensed is not None and own.msg.t - sensed.t > stale:
            sensed = None
        t = own.msg.t + (now - own.recv)
        return Inputs(own.msg.k, t, control_args(own.msg, prev, nxt, sensed))
