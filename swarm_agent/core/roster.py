"""Team membership: who is alive, who links to whom on the ring, and where the slots are.

A pure function of the live set (no clock, no I/O), so that the world-sim process, the
agents and the in-process simulator all derive the same ring and the same slots from the
same roster.

Two policies decide the slot angles once robots are missing:

``"respace"`` (default)
    The ``m`` live robots, sorted by id, take the evenly spaced angles
    ``phi = 2 pi r / m`` of their rank ``r``. The formation closes up.
``"hold"``
    Every live robot keeps ``phi_i = 2 pi i / n``; the dead robots' slots stay empty.

In both, the ring links every live robot to the nearest live ids before and after it
(mod ``n``). With every robot alive both policies give ``phi_i = 2 pi i / n`` and the
neighbours ``i - 1``, ``i + 1``, exactly as :func:`swarm_agent.core.slot_angles`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

__all__ = ["ROSTER_POLICIES", "Roster", "make_roster"]

#: Slot policies once robots are missing.
ROSTER_POLICIES = ("respace", "hold")


@dataclass(frozen=True)
class Roster:
    """Membership of an ``n``-robot team.

    Attributes
    ----------
    n : int
        Team size (ids ``0 .. n-1``).
    live : tuple of int
        Live ids, sorted, without duplicates.
    policy : str
        One of :data:`ROSTER_POLICIES`.
    """

    n: int
    live: tuple[int, ...]
    policy: str = "respace"

    def __post_init__(self) -> None:
        if not (isinstance(self.n, int) and 1 <= self.n <= 10000):
            raise ValueError(f"Roster.n must be an integer in [1, 10000], got {self.n!r}")
        if self.policy not in ROSTER_POLICIES:
            raise ValueError(f"Roster.policy must be one of {ROSTER_POLICIES}, got {self.policy!r}")
        if tuple(sorted(set(self.live))) != self.live:
            raise ValueError(f"Roster.live must be sorted and unique, got {self.live!r}")
        if any(not 0 <= i < self.n for i in self.live):
            raise ValueError(f"Roster.live ids must be in [0, {self.n}), got {self.live!r}")

    def phi(self, i: int) -> float:
        """Slot angle of robot ``i``, rad (``i`` need not be live: it is ranked as if it were)."""
        if self.policy == "hold":
            return 2.0 * math.pi * i / self.n
        ids = sorted({*self.live, i})
        return 2.0 * math.pi * ids.index(i) / len(ids)

    def phis(self) -> NDArray[np.float64]:
        """Slot angles of all ``n`` robots (a dead robot's as if it rejoined now), rad."""
        import numpy as np

        if self.policy == "hold" or len(self.live) == self.n:
            return 2.0 * math.pi * np.arange(self.n) / self.n
        return np.array([self.phi(i) for i in range(self.n)])

    def neighbours(self, i: int) -> tuple[int, int]:
        """Ids of robot ``i``'s ring neighbours among the live robots (and ``i`` itself).

        With fewer than two other live robots, the missing side repeats the one there is,
        and a lone robot is its own neighbour (the controller then treats the link as its
        own pose, which adds nothing).
        """
        ids = sorted({*self.live, i})
        r = ids.index(i)
        return ids[(r - 1) % len(ids)], ids[(r + 1) % len(ids)]

    def links(self) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Prev and next neighbour of every id ``0 .. n-1``, as index arrays."""
        import numpy as np

        if len(self.live) == self.n:
            idx = np.arange(self.n)
            return (idx - 1) % self.n, (idx + 1) % self.n
        pairs = [self.neighbours(i) for i in range(self.n)]
        return (np.array([p for p, _ in pairs], dtype=np.intp),
                np.array([q for _, q in pairs], dtype=np.intp))


def make_roster(n: int, live: Iterable[int], policy: str = "respace") -> Roster:
    """Build a :class:`Roster` from any iterable of live ids (ids outside the team ignored)."""
    return Roster(n, tuple(sorted({int(i) for i in live if 0 <= int(i) < n})), policy)
