"""The record of a run: :class:`TeamLog`, what both world loops fill sample by sample."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["LogSink", "TeamLog", "empty_log", "log_bytes"]

Array = NDArray[np.float64]


@dataclass
class TeamLog:
    """Everything a run records, sample ``k`` at ``t[k]`` (the command applies over the step).

    Shapes are (T,), (T, n, 3), (T, n, 2) and (T, n) as named in the fields.
    """

    t: Array
    q: Array
    q_d: Array
    wheels: Array
    sigma2_err: Array
    sigma3_err: Array
    lam2: Array
    lam3: Array
    contrib: Array
    task1_active: Array
    saturated: Array
    min_separation: Array
    overlap_pairs: set[tuple[int, int]] = field(default_factory=set)
    #: (T, n, 3) poses the robots reported (odometry), where a backend's differ from ``q``.
    q_reported: Array | None = None
    #: (T, n, 2) wheel speeds the actuators ran at, where a backend's differ from ``wheels``.
    wheels_applied: Array | None = None
    #: (T, n) the feasibility bound scaled the adapted gains (``ControllerParams.gain_bound``).
    gain_bounded: Array | None = None
    #: (T, n, 3) gains a teacher controller chose in the same states (``simulate(teacher=)``).
    lam2_teacher: Array | None = None
    lam3_teacher: Array | None = None

    def record(self, k: int, *, q: Array, q_d: Array, wheels: Array, sigma2_err: Array,
               sigma3_err: Array, lam2: Array, lam3: Array, contrib: Array,
               task1_active: NDArray[np.bool_], saturated: NDArray[np.bool_],
               min_separation: float, gain_bounded: NDArray[np.bool_] | None = None) -> None:
        """Store sample ``k`` (the arrays are copied).

        A streaming sink (:class:`LogSink`) has the same method, so the world step records
        into either.
        """
        self.q[k], self.q_d[k], self.wheels[k] = q, q_d, wheels
        self.sigma2_err[k], self.sigma3_err[k] = sigma2_err, sigma3_err
        self.lam2[k], self.lam3[k], self.contrib[k] = lam2, lam3, contrib
        self.task1_active[k], self.saturated[k] = task1_active, saturated
        if gain_bounded is not None and self.gain_bounded is not None:
            self.gain_bounded[k] = gain_bounded
        self.min_separation[k] = min_separation

    def record_applied(self, k: int, *, q_reported: Array, wheels_applied: Array) -> None:
        """Store sample ``k``'s reported poses and applied wheel speeds (non-ideal backends)."""
        if self.q_reported is None or self.wheels_applied is None:
            raise ValueError("this log was allocated without reported poses")
        self.q_reported[k], self.wheels_applied[k] = q_reported, wheels_applied

    def close(self) -> None:
        """Nothing to flush: the log is in memory (the sinks' common interface)."""


class LogSink(Protocol):
    """What a world step records into: :class:`TeamLog`, or a streaming log."""

    overlap_pairs: set[tuple[int, int]]

    def record(self, k: int, *, q: Array, q_d: Array, wheels: Array, sigma2_err: Array,
               sigma3_err: Array, lam2: Array, lam3: Array, contrib: Array,
               task1_active: NDArray[np.bool_], saturated: NDArray[np.bool_],
               min_separation: float, gain_bounded: NDArray[np.bool_] | None = None) -> None:
        """Store sample ``k``."""

    def record_applied(self, k: int, *, q_reported: Array, wheels_applied: Array) -> None:
        """Store sample ``k``'s reported poses and applied wheel speeds."""

    def close(self) -> object:
        """Flush what is buffered (a sink may return its reductions)."""


def empty_log(T: int, n: int, dt: float, *, reported: bool = False,
              teacher: bool = False) -> TeamLog:
    """A log of ``T`` samples of ``n`` robots, ``t[k] = k dt``, to be filled.

    Parameters
    ----------
    T, n : int
        Samples and robots.
    dt : float
        Step, s.
    reported : bool
        Also hold the reported poses and applied wheels (a backend that is not ideal).
    teacher : bool
        Also hold a teacher controller's gains.

    Returns
    -------
    TeamLog
        Arrays allocated, not initialised (``gain_bounded`` is zeros).
    """
    log = TeamLog(
        t=np.arange(T, dtype=float) * dt, q=np.empty((T, n, 3)), q_d=np.empty((T, n, 3)),
        wheels=np.empty((T, n, 2)), sigma2_err=np.empty((T, n, 3)),
        sigma3_err=np.empty((T, n, 3)), lam2=np.empty((T, n, 3)), lam3=np.empty((T, n, 3)),
        contrib=np.empty((T, n, 3)), task1_active=np.empty((T, n), bool),
        saturated=np.empty((T, n), bool), min_separation=np.empty(T),
        gain_bounded=np.zeros((T, n), bool),
    )
    if reported:
        log.q_reported, log.wheels_applied = np.empty((T, n, 3)), np.empty((T, n, 2))
    if teacher:
        log.lam2_teacher, log.lam3_teacher = np.empty((T, n, 3)), np.empty((T, n, 3))
    return log


def log_bytes(T: int, n: int, *, reported: bool = False, teacher: bool = False) -> int:
    """Bytes :func:`empty_log` allocates for ``T`` samples of ``n`` robots."""
    floats = 3 * 7 + 2 + (5 if reported else 0) + (6 if teacher else 0)
    return T * (16 + n * (8 * floats + 3))
