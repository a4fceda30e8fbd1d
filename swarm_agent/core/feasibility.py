"""Is a shape feasible for a team? Slot spacing against the robots' footprint.

A shape whose neighbouring slots are closer than two robot radii is legal (the schedule is
valid) but cannot be reached without contact. Such a change is accepted, with a warning
that names the smallest slot spacing; collision avoidance (task 1) keeps its priority over
the formation, so the robots stop short of their slots instead of colliding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .shapes import ShapeSchedule, min_slot_spacing, shape_state

__all__ = ["SpacingReport", "spacing_report"]


@dataclass(frozen=True)
class SpacingReport:
    """Smallest neighbour slot spacing of a schedule over a time window."""

    robots: int
    min_spacing_m: float
    at_t_s: float
    footprint_m: float

    @property
    def feasible(self) -> bool:
        """True if neighbouring slots stay at least one footprint (2 r) apart."""
        return self.min_spacing_m >= self.footprint_m

    def warning(self) -> str:
        """One line for logs and the operator."""
        return (f"infeasible shape for {self.robots} robots: the minimum slot spacing is "
                f"{self.min_spacing_m:.3f} m (at t = {self.at_t_s:.1f} s), below the robots' "
                f"footprint of {self.footprint_m:.3f} m (2 x radius); accepted, and collision "
                "avoidance keeps its priority, so robots will stop short of their slots")


def spacing_report(schedule: ShapeSchedule, robots: int, *, t_from: float, t_to: float,
                   radius: float, samples: int = 41) -> SpacingReport:
    """Sample ``schedule`` on ``[t_from, t_to]`` and report its smallest slot spacing.

    Parameters
    ----------
    schedule : ShapeSchedule
        The schedule (a ramp from ``t_from`` to ``t_to`` is sampled at ``samples`` times).
    robots : int
        Team size.
    t_from, t_to : float
        Window, s.
    radius : float
        Robot footprint radius, m.
    samples : int
        Number of sample times.
    """
    if not (robots >= 1 and math.isfinite(radius) and radius >= 0.0 and samples >= 1):
        raise ValueError("robots >= 1, radius >= 0 and samples >= 1 are required")
    times = np.linspace(t_from, max(t_from, t_to), samples)
    spacing = [min_slot_spacing(shape_state(schedule, float(t)), robots) for t in times]
    j = int(np.argmin(spacing))
    return SpacingReport(robots, float(spacing[j]), float(times[j]), 2.0 * radius)
