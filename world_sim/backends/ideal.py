"""The ``ideal`` backend: eq. (1) integrated exactly, what the in-process simulator always did."""

from __future__ import annotations

import numpy as np

from swarm_agent.core import integrate_unicycle

from .base import Array, Backend

__all__ = ["IdealBackend"]


class IdealBackend(Backend):
    """Perfect robots: the command holds over the step and the pose is known exactly."""

    kind = "ideal"
    lockstep = True

    def __init__(self, ids: tuple[int, ...], *, wheel_max_speed: float, half_axle: float) -> None:
        super().__init__(ids, wheel_max_speed=wheel_max_speed, half_axle=half_axle)
        self._q = np.zeros((self.size, 3))
        self._w = np.zeros((self.size, 2))

    def reset(self, q0: Array) -> None:
        """Place the robots at ``q0`` with zero speed."""
        self._q = np.array(q0, dtype=float).reshape(self.size, 3)
        self._w = np.zeros((self.size, 2))

    def apply(self, wheels: Array, *, dt: float) -> None:
        """Hold ``wheels`` over ``dt`` and integrate eq. (1) exactly."""
        w = self._safe(wheels)
        self._q = integrate_unicycle(self._q, w, dt=dt, half_axle=self.half_axle)
        self._w = w

    def adopt(self, q: Array, wheels: Array, *, rejected: int = 0) -> None:
        """Take the state one step of :mod:`world_sim.step_compiled` moved the robots to.

        ``q`` and ``wheels`` are what :meth:`apply` would have left (the compiled step made
        the command safe and integrated it the same way); ``rejected`` its non-finite rows.
        """
        self._q, self._w = q, wheels
        self.rejected_commands += rejected

    def pose(self) -> Array:
        """The exact pose."""
        return self._q

    def true_pose(self) -> Array:
        """The exact pose."""
        return self._q

    def wheels(self) -> Array:
        """The last command."""
        return self._w
