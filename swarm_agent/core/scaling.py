"""Presets at any team size: the shape grows with the team so that slots keep apart.

The paper's presets place ``n`` slots at equal angles on a superellipse of fixed size, so
above the paper's team size neighbouring slots crowd together (S2 with 10,000 robots: 5 mm
apart, footprints 0.5 m wide). :func:`team_scale` gives the factor by which to scale a
preset's geometry for a team, :func:`scale_scenario` applies it, and
:func:`slot_clearance` measures the result.

The default rule (``spacing=None``): at the paper's team size the preset is unchanged; at
any other size the geometry grows (it never shrinks) just enough that the smallest distance
between neighbouring slots is the preset's own at its paper size, and never less than two
footprint radii plus :data:`SLOT_MARGIN`. Above the paper's size that is a growth in
proportion to the team; below it only a crowded shape grows (S3's diamond bunches slots
at its tips: 0.44 m apart at the paper's 21 robots, which the paper ran as it is).

The scaled preset is the paper's seen larger (:func:`scale_scenario`): lengths and the
shape's time constants grow by the same factor, so that the slots move at the paper's
speeds. Without the time scaling a transition of S2 grown 474 times for 10,000 robots
would ask 16 m/s of its slots at the start, seven times what a wheel can do.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from .scenarios import Scenario, get_scenario
from .shapes import ShapeSchedule, signed_power, slot_angles

__all__ = ["LARGE_TEAMS", "SLOT_MARGIN", "large_team", "scale_scenario", "slot_clearance",
           "team_scale"]

#: Clearance that scaled slots keep beyond two footprint radii, m (the random-start rule's).
SLOT_MARGIN = 0.3

#: Named large teams of ``swarm sim``: name -> (preset, robots).
LARGE_TEAMS: dict[str, tuple[str, int]] = {
    "S1-1k": ("S1", 1000), "S2-1k": ("S2", 1000), "S2-10k": ("S2", 10000),
    "S2-100k": ("S2", 100000), "S2-1M": ("S2", 1000000), "S4-10k": ("S4", 10000),
}

Array = NDArray[np.float64]

#: Points of the transition (blend fraction 0 .. 1) where :func:`slot_clearance` looks.
_SAMPLES = 21


def slot_clearance(schedule: ShapeSchedule, n: int) -> float:
    """Smallest distance between neighbouring slots of an ``n``-robot team over a schedule.

    Parameters
    ----------
    schedule : ShapeSchedule
        The formation.
    n : int
        Team size.

    Returns
    -------
    float
        Metres; inf for fewer than two robots.

    Notes
    -----
    Every parameter of a schedule moves with the same blend fraction ``f`` from 0 to 1, and
    centre and rotation do not change distances, so the shape is sampled at 21 values of
    ``f``. O(n) per sample: slots ``i`` and ``i + 1`` (mod n), placed as
    :func:`~swarm_agent.core.slots` places them (eq. 11 with the star of eq. 22).
    """
    if n < 2:
        return math.inf
    s = schedule
    phi = slot_angles(n)
    cph, sph = np.cos(phi), np.sin(phi)
    star = np.cos(s.star_lobes * phi) if s.star_lobes else np.zeros_like(phi)
    best = math.inf
    powers: tuple[float, Array, Array] | None = None
    for f in np.linspace(0.0, 1.0, _SAMPLES).tolist():
        def lerp(i: float, fin: float, f: float = f) -> float:
            return i + (fin - i) * f

        m, d = lerp(s.m_i, s.m_f), lerp(s.star_offset_i, s.star_offset_f)
        if powers is None or powers[0] != m:
            powers = (m, signed_power(cph, m), signed_power(sph, m))
        x = powers[1] * (lerp(s.a_i, s.a_f) + d * star)
        y = powers[2] * (lerp(s.b_i, s.b_f) + d * star)
        dx, dy = x - np.roll(x, -1), y - np.roll(y, -1)
        best = min(best, float(np.sqrt(np.min(dx * dx + dy * dy))))
    return best


def team_scale(scenario: Scenario, robots: int, *, radius: float,
               spacing: float | None = None) -> float:
    """Factor by which to scale a preset's geometry for a team of ``robots``.

    Parameters
    ----------
    scenario : Scenario
        The preset, as the paper gives it.
    robots : int
        Team size.
    radius : float
        Footprint radius, m.
    spacing : float, optional
        Smallest neighbouring-slot distance wanted, m. Default: 1 at the paper's team size;
        at any other size the factor (at least 1, never a shrink) that keeps neighbouring
        slots as far apart as at the paper's size, and at least ``2 radius + SLOT_MARGIN``.

    Returns
    -------
    float
        The factor; exactly 1.0 for the paper's presets at their team sizes by default.
    """
    if spacing is not None and not (math.isfinite(spacing) and spacing > 0.0):
        raise ValueError(f"spacing must be a positive number of metres, got {spacing!r}")
    if robots < 2 or (spacing is None and robots == scenario.robots):
        return 1.0
    have = slot_clearance(scenario.schedule, robots)
    if spacing is not None:
        return spacing / have
    paper = slot_clearance(scenario.schedule, scenario.robots)
    return max(1.0, max(paper, 2.0 * radius + SLOT_MARGIN) / have)


def scale_scenario(scenario: Scenario, factor: float) -> Scenario:
    """The preset seen ``factor`` times larger: the same motion at the same speeds.

    Lengths (radii, star offset, centre, the half-width of the square of random starts)
    and the shape's times (``tau``, ``t0``) scale by ``factor``; velocities stay, rotation
    rates divide by it. Slots then move at the paper's speeds, which a robot can follow.
    The preset's duration does not scale.

    Parameters
    ----------
    scenario : Scenario
        The preset.
    factor : float
        Positive scale; 1 returns ``scenario`` itself.

    Returns
    -------
    Scenario

    Raises
    ------
    ValueError
        If the scaled shape leaves :class:`~swarm_agent.core.ShapeSchedule`'s bounds.
    """
    if not (math.isfinite(factor) and factor > 0.0):
        raise ValueError(f"scale factor must be positive and finite, got {factor!r}")
    if factor == 1.0:
        return scenario
    s = scenario.schedule
    lengths = ("a_i", "a_f", "b_i", "b_f", "star_offset_i", "star_offset_f", "center_x",
               "center_y", "tau", "t0")
    schedule = replace(s, **{k: getattr(s, k) * factor for k in lengths},
                       rotation_rate=s.rotation_rate / factor)
    return replace(scenario, schedule=schedule,
                   random_half_width=scenario.random_half_width * factor,
                   description=f"{scenario.description}, scaled x{factor:.4g}")


def large_team(name: str) -> tuple[Scenario, int] | None:
    """The preset and team size of a :data:`LARGE_TEAMS` name (case-insensitive), or None."""
    for key, (preset, robots) in LARGE_TEAMS.items():
        if key.lower() == name.strip().lower():
            return get_scenario(preset), robots
    return None
