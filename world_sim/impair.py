"""Impairments of the in-process link between the world and the controllers (robustness study).

The in-process engine hands every robot its exact inputs at once. The distributed runtime
does not: sensors are noisy, messages arrive late or not at all. :class:`Impairments`
names four such departures, and :class:`ImpairedLink` applies them between
:meth:`world_sim.step.WorldStep.sense` and the control step, and between the control step
and the wheels, without touching the control law:

* **sensing noise**: the closest robot's range and bearing, measured from the robot's
  believed pose, get seeded Gaussian noise (standard deviations ``range_noise_m``,
  ``bearing_noise_rad``); a range never goes below 0. No reading stays no reading.
* **state delay**: every input of the control step (own pose and wheel speeds, the sensed
  closest robot, the two neighbours' poses) is ``state_delay_s`` old; before the run has
  lasted that long, the start's inputs.
* **command delay**: a command reaches the wheels ``cmd_delay_s`` after the control step
  that computed it; until the first one arrives the wheels stand still.
* **packet loss**: each message of each robot and step (its own state, its sensed reading,
  each neighbour's state, its command) is lost with probability ``loss``, independently.
  The receiver then keeps what it last received, as the agent's input latch does
  (swarm_agent/agent/latch.py) and as the world keeps a robot's last command. The first
  step is always received (the lockstep start).

Delays are whole control periods (a multiple of ``dt``, checked). The random stream is
``numpy.random.default_rng([seed, 28])`` of the run's seed: the same seed gives the same
noise and losses, and the start draw is not disturbed.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, fields
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["IMPAIRMENT_FIELDS", "ImpairedLink", "Impairments", "LinkInputs"]

Array = NDArray[np.float64]

#: Each field, its allowed range and its unit (the sweep's ``[impairments.NAME]`` keys).
IMPAIRMENT_FIELDS: dict[str, tuple[float, float, str]] = {
    "range_noise_m": (0.0, 5.0, "m"),
    "bearing_noise_rad": (0.0, math.pi, "rad"),
    "state_delay_s": (0.0, 10.0, "s"),
    "cmd_delay_s": (0.0, 10.0, "s"),
    "loss": (0.0, 0.99, "probability"),
}


@dataclass(frozen=True)
class Impairments:
    """Sensing noise, delays and packet loss of one run (module doc); all 0: none.

    Raises
    ------
    ValueError
        For a value that is not a finite number in its range (:data:`IMPAIRMENT_FIELDS`).
    """

    range_noise_m: float = 0.0
    bearing_noise_rad: float = 0.0
    state_delay_s: float = 0.0
    cmd_delay_s: float = 0.0
    loss: float = 0.0

    def __post_init__(self) -> None:
        for name, (lo, hi, unit) in IMPAIRMENT_FIELDS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}] ({unit}), "
                                 f"got {v!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Impairments:
        """From a mapping of field names; an unknown name is a ValueError naming the known."""
        unknown = sorted(set(data) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown impairment(s) {unknown}; known: "
                             f"{', '.join(IMPAIRMENT_FIELDS)}")
        return cls(**data)

    def to_dict(self) -> dict[str, float]:
        """The fields that are not 0 (JSON-ready; empty for none)."""
        return {k: float(v) for k, v in asdict(self).items() if v != 0.0}

    @property
    def active(self) -> bool:
        """Whether anything departs from the exact link."""
        return bool(self.to_dict())

    def steps(self, dt: float) -> tuple[int, int]:
        """``(state_delay, cmd_delay)`` in control periods.

        Raises
        ------
        ValueError
            If a delay is not a whole number of periods ``dt``.
        """
        out = []
        for name in ("state_delay_s", "cmd_delay_s"):
            v = getattr(self, name)
            k = round(v / dt)
            if abs(k * dt - v) > 1e-9 * max(1.0, v):
                raise ValueError(f"{name} ({v:g} s) must be a whole number of control periods "
                                 f"(dt = {dt:g} s)")
            out.append(k)
        return out[0], out[1]


class LinkInputs(NamedTuple):
    """What the controllers see at one step (each row the receiving robot's).

    Own poses and wheels, the sensed closest robot, the previous and the next neighbour's
    poses.
    """

    q: Array
    wheels: Array
    obstacle: Array
    q_prev: Array
    q_next: Array


class ImpairedLink:
    """The state of one run's impaired link (module doc).

    Parameters
    ----------
    imp : Impairments
        What to apply.
    n : int
        Team size.
    dt : float
        Control period, s.
    seed : int
        The run's seed.
    """

    def __init__(self, imp: Impairments, n: int, *, dt: float, seed: int) -> None:
        self.imp, self.n = imp, n
        self.state_steps, self.cmd_steps = imp.steps(dt)
        self.rng = np.random.default_rng([int(seed), 28])
        self._views: deque[tuple[Array, Array, Array]] = deque(maxlen=self.state_steps + 1)
        self._held: LinkInputs | None = None
        self._cmds: deque[Array] = deque([np.zeros((n, 2))] * self.cmd_steps)
        self._wheel_cmd = np.zeros((n, 2))
        self.lost = 0  # messages lost so far

    def _noisy(self, q: Array, obstacle: Array) -> Array:
        imp = self.imp
        if imp.range_noise_m == 0.0 and imp.bearing_noise_rad == 0.0:
            return obstacle
        rel = obstacle - q[:, :2]
        rng = np.hypot(rel[:, 0], rel[:, 1])
        bearing = np.arctan2(rel[:, 1], rel[:, 0]) - q[:, 2]
        rng = np.maximum(rng + self.rng.normal(0.0, imp.range_noise_m, self.n), 0.0)
        bearing = bearing + self.rng.normal(0.0, imp.bearing_noise_rad, self.n)
        ang = q[:, 2] + bearing
        out = q[:, :2] + rng[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        out[np.isnan(obstacle).any(axis=1)] = np.nan  # no reading stays no reading
        return out

    def inputs(self, q: Array, wheels: Array, obstacle: Array, prev: NDArray[Any],
               nxt: NDArray[Any]) -> LinkInputs:
        """The controllers' inputs at this step.

        From the world's (reported poses, measured wheels, sensed closest robot in the
        believed frame) and the ring links.
        """
        self._views.append((q.copy(), wheels.copy(), self._noisy(q, obstacle)))
        vq, vw, vo = self._views[0]  # state_steps old (or the start's)
        fresh = LinkInputs(vq, vw, vo, vq.take(prev, axis=0), vq.take(nxt, axis=0))
        held = self._held
        if held is None or self.imp.loss == 0.0:
            self._held = fresh
            return fresh
        keep = self.rng.random((4, self.n)) >= self.imp.loss
        self.lost += int(self.n * 4 - keep.sum())
        own, sensed, kp, kn = keep[0][:, None], keep[1][:, None], keep[2][:, None], keep[3][:, None]
        self._held = LinkInputs(np.where(own, fresh.q, held.q),
                                np.where(own, fresh.wheels, held.wheels),
                                np.where(sensed, fresh.obstacle, held.obstacle),
                                np.where(kp, fresh.q_prev, held.q_prev),
                                np.where(kn, fresh.q_next, held.q_next))
        return self._held

    def command(self, cmd: Array) -> Array:
        """The wheel commands the robots execute over this step, given the step's commands."""
        self._cmds.append(np.array(cmd, dtype=float))
        arrived = self._cmds.popleft()
        if self.imp.loss > 0.0:
            keep = self.rng.random(self.n) >= self.imp.loss
            self.lost += int(self.n - keep.sum())
            arrived = np.where(keep[:, None], arrived, self._wheel_cmd)
        self._wheel_cmd = arrived
        return arrived
