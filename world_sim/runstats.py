"""Streaming reductions of a run: Table 1 and the safety counts, chunk by chunk.

:class:`RunStats` takes a run's samples in chunks (any split along time) and keeps O(n)
numbers per robot, never O(T x n). Its per-robot Table 1 equals
:func:`swarm_agent.core.per_robot_table1` over the whole log bit for bit: the travelled
distance is the same step norms summed in the same (sequential) order as numpy's
``sum(axis=0)``, the extremes and the last sample are order-free (``tests/test_columnar.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import TABLE1_KEYS

__all__ = ["ACTIVITY_THRESHOLD", "RunStats"]

Array = NDArray[np.float64]

#: A task "acts" at a sample when its wheel contribution exceeds this, m/s.
ACTIVITY_THRESHOLD = 1e-9


@dataclass
class _Track:
    """Travelled distance and last pose of one pose stream (true or reported)."""

    travelled: Array
    last: Array | None = None

    def update(self, q: Array) -> None:
        # x and y as (T, n) planes (contiguous in the columnar log's buffers)
        x, y = q[:, :, 0], q[:, :, 1]
        if self.last is not None:
            x = np.concatenate([self.last[None, :, 0], x])
            y = np.concatenate([self.last[None, :, 1], y])
        if x.shape[0] > 1:
            dx, dy = np.diff(x, axis=0), np.diff(y, axis=0)
            # np.linalg.norm(..., axis=2) of the (dx, dy) pairs, the same operations
            steps = np.sqrt(dx * dx + dy * dy)
            # the running sum first, then each step: numpy's sum(axis=0) adds row by row
            self.travelled = np.add.reduce(np.concatenate([self.travelled[None], steps]), axis=0)
        self.last = np.array(q[-1])


@dataclass
class RunStats:
    """Per-robot and team reductions of a run, updated one chunk of samples at a time.

    Parameters
    ----------
    n : int
        Team size.
    """

    n: int
    samples: int = 0
    t: list[float] = field(default_factory=list)
    overlap_pairs: set[tuple[int, int]] = field(default_factory=set)
    reported: bool = False
    applied: bool = False
    gain_bound: bool = False
    _true: _Track = field(init=False)
    _rep: _Track = field(init=False)
    _wmin: Array = field(init=False)
    _wmax: Array = field(init=False)
    _last_qd: Array | None = field(init=False, default=None)
    _counts: dict[str, int] = field(init=False)
    _peak: dict[str, float] = field(init=False)
    _bounds: Array = field(init=False)

    def __post_init__(self) -> None:
        n = self.n
        self._true, self._rep = _Track(np.zeros(n)), _Track(np.zeros(n))
        self._wmin, self._wmax = np.full((n, 2), np.inf), np.full((n, 2), -np.inf)
        self._counts = dict.fromkeys(("saturated", "gain_bounded", "task1", "task2", "task3"), 0)
        self._peak = {"wheel": 0.0, "applied": 0.0, "sep": np.inf}
        self._bounds = np.array([np.inf, np.inf, -np.inf, -np.inf])

    def update(self, chunk: dict[str, Any]) -> None:
        """Take the next ``Tc`` samples: arrays of shape (Tc, n, ...) keyed as TeamLog's fields.

        Needs ``t``, ``q``, ``q_d``, ``wheels``, ``contrib``, ``task1_active``,
        ``saturated`` and ``min_separation``; ``gain_bounded``, ``q_reported`` and
        ``wheels_applied`` where the run has them; ``task_active`` (Tc, n, 2), tasks 2 and
        3 above :data:`ACTIVITY_THRESHOLD`, when the caller has it already. Any strides:
        the reductions take (Tc, n) planes of each component.
        """
        q, q_d, w = chunk["q"], chunk["q_d"], chunk["wheels"]
        if q.shape[0] == 0:
            return
        self.samples += q.shape[0]
        self.t.extend(np.asarray(chunk["t"], float).tolist())
        self._true.update(q)
        self._last_qd = np.array(q_d[-1])
        wlo = np.stack([w[:, :, j].min(axis=0) for j in range(2)], axis=1)  # per wheel plane
        whi = np.stack([w[:, :, j].max(axis=0) for j in range(2)], axis=1)
        self._wmin = np.minimum(self._wmin, wlo)
        self._wmax = np.maximum(self._wmax, whi)
        c = self._counts
        c["saturated"] += int(np.count_nonzero(chunk["saturated"]))
        c["task1"] += int(np.count_nonzero(chunk["task1_active"]))
        active = chunk.get("task_active")  # tasks 2 and 3, when the caller has them
        if active is None:
            active = np.asarray(chunk["contrib"])[..., 1:] > ACTIVITY_THRESHOLD
        c["task2"] += int(np.count_nonzero(active[..., 0]))
        c["task3"] += int(np.count_nonzero(active[..., 1]))
        if chunk.get("gain_bounded") is not None:
            self.gain_bound = True
            c["gain_bounded"] += int(np.count_nonzero(chunk["gain_bounded"]))
        peak = float(max(np.max(whi), -np.min(wlo)))  # max |w| (NaN as np.max), no |w| array
        self._peak["wheel"] = max(self._peak["wheel"], peak)
        applied = chunk.get("wheels_applied")
        if applied is not None:
            self.applied = True
            peak = float(max(np.max(applied), -np.min(applied)))
        self._peak["applied"] = max(self._peak["applied"], peak)
        self._peak["sep"] = min(self._peak["sep"], float(np.min(chunk["min_separation"])))
        if chunk.get("q_reported") is not None:
            self.reported = True
            self._rep.update(chunk["q_reported"])
        # x and y extremes of poses and slots (numpy's: a NaN anywhere gives NaN)
        lo = [np.minimum(q[:, :, j].min(), q_d[:, :, j].min()) for j in range(2)]
        hi = [np.maximum(q[:, :, j].max(), q_d[:, :, j].max()) for j in range(2)]
        self._bounds = np.concatenate([np.minimum(self._bounds[:2], lo),
                                       np.maximum(self._bounds[2:], hi)])

    @classmethod
    def from_log(cls, log: Any) -> RunStats:
        """Reductions of an in-memory :class:`~world_sim.engine.TeamLog` (one chunk)."""
        stats = cls(int(log.q.shape[1]))
        stats.update({name: getattr(log, name) for name in (
            "t", "q", "q_d", "wheels", "contrib", "task1_active", "saturated", "min_separation",
            "gain_bounded", "q_reported", "wheels_applied")})
        stats.overlap_pairs = set(log.overlap_pairs)
        return stats

    def _table1(self, track: _Track) -> dict[str, Array]:
        if track.last is None or self._last_qd is None:
            raise ValueError("no samples recorded")
        travelled = track.travelled * 1e3
        abs_err = np.linalg.norm(track.last[:, :2] - self._last_qd[:, :2], axis=1) * 1e3
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(travelled > 0.0, 100.0 * abs_err / travelled, np.nan)
        values = (self._wmin[:, 0] * 1e3, self._wmax[:, 0] * 1e3, self._wmin[:, 1] * 1e3,
                  self._wmax[:, 1] * 1e3, travelled, abs_err, rel)
        return dict(zip(TABLE1_KEYS, values, strict=True))

    def per_robot(self) -> dict[str, Array]:
        """Per-robot Table 1 (as :func:`~swarm_agent.core.per_robot_table1`)."""
        return self._table1(self._true)

    def per_robot_reported(self) -> dict[str, Array] | None:
        """The same from the reported (odometry) poses, or None if the run has none."""
        return self._table1(self._rep) if self.reported else None

    @property
    def counts(self) -> dict[str, int]:
        """Saturated, gain-bounded and task-active (robot, sample) counts."""
        return dict(self._counts)

    @property
    def max_wheel(self) -> float:
        """Largest commanded wheel speed, m/s."""
        return self._peak["wheel"]

    @property
    def max_applied(self) -> float:
        """Largest applied wheel speed (the commanded one where the backends are ideal), m/s."""
        return self._peak["applied"]

    @property
    def min_separation(self) -> float:
        """Smallest centre distance over the run, m."""
        return self._peak["sep"]

    @property
    def bounds(self) -> Array:
        """``[xmin, ymin, xmax, ymax]`` of every pose and slot, m."""
        return self._bounds.copy()
