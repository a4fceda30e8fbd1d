"""Named presets of the paper's simulations S1-S4 and experiments E1-E8."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from .shapes import ShapeSchedule

__all__ = [
    "PAPER_TABLE1",
    "READINGS",
    "SCENARIOS",
    "START_HEADINGS",
    "STAR_LOBES",
    "TABLE1_KEYS",
    "Scenario",
    "get_scenario",
]

#: Start headings of :attr:`Scenario.start_heading`.
START_HEADINGS = ("slot", "aligned", "random")

#: k of ``beta = k * phi`` in eq. (22); the paper does not give it (docs/interpretation.md).
STAR_LOBES = 5

TABLE1_KEYS = (
    "vL_min_mm_s", "vL_max_mm_s", "vR_min_mm_s", "vR_max_mm_s",
    "travelled_mm", "abs_error_mm", "rel_error_pct",
)

#: Table 1 of the seed paper (averages over robots).
PAPER_TABLE1: dict[str, tuple[float, ...]] = {
    "S1": (-982.5, 1217.3, -1118.6, 1295.7, 14691.3, 201.5, 1.2),
    "S2": (-395.7, 596.3, -604.1, 383.7, 1986.0, 62.3, 3.1),
    "S3": (-966.5, 1679.5, -1603.7, 1136.0, 5859.8, 56.8, 1.2),
    "S4": (-470.5, 905.6, -906.0, 470.1, 5402.3, 49.1, 1.5),
    "E1": (-174.8, 1831.0, -287.6, 1877.6, 11268.7, 63.0, 0.7),
    "E2": (-15.0, 735.0, -738.0, 65.4, 3239.2, 64.1, 2.7),
    "E3": (-460.6, 688.1, -700.0, 431.1, 3523.1, 170.4, 4.8),
    "E4": (-79.4, 968.2, -968.5, 137.8, 2830.5, 84.8, 3.1),
    "E5": (-1512.4, 1011.1, -966.4, 1023.0, 11194.3, 71.1, 0.5),
    "E6": (-242.8, 644.5, -644.6, 239.1, 906.4, 44.7, 4.9),
    "E7": (-6.6, 60.4, -13.1, 61.8, 2839.9, 187.0, 7.2),
    "E8": (-430.8, 738.9, -732.0, 441.2, 2737.9, 28.2, 1.1),
}


@dataclass(frozen=True)
class Scenario:
    """A named run: shape schedule, team size, duration and initial condition.

    Attributes
    ----------
    name : str
        ``"S1"`` .. ``"S4"``, ``"E1"`` .. ``"E8"``.
    description : str
        One line from the paper.
    schedule : ShapeSchedule
        Formation parameters in time.
    robots : int
        The paper's team size.
    duration : float
        Default duration, s: to the end of the transition (5 tau).
    start : str
        ``"slots"`` (on the slots at t = 0, heading ``theta_d``) or ``"random"``.
    random_half_width : float
        Half-width of the square of random starts, m.
    hardware : tuple of int
        Robots that are real in the paper (E1-E8); the hybrid-teams backends use it.
    start_heading : str
        Headings of a start on the slots: ``"slot"`` (``theta_d``, the default),
        ``"aligned"`` (every robot at ``start_heading_angle``, as a lab lines robots up) or
        ``"random"`` (uniform in [-pi, pi), seeded by the run's seed). Random starts ignore it.
    start_heading_angle : float
        Heading of an ``"aligned"`` start, rad.
    backend : str
        Backend spec for every robot (e.g. ``"pioneer"``, docs/hardware.md); empty: ideal.
    table1_row : str
        Row of the paper's Table 1 the run is compared with; empty: the preset's ``name``.
    """

    name: str
    description: str
    schedule: ShapeSchedule
    robots: int
    duration: float
    start: str = "slots"
    random_half_width: float = 15.0
    hardware: tuple[int, ...] = ()
    start_heading: str = "slot"
    start_heading_angle: float = 0.0
    backend: str = ""
    table1_row: str = ""

    def __post_init__(self) -> None:
        if self.start_heading not in START_HEADINGS:
            raise ValueError(f"Scenario.start_heading must be one of {START_HEADINGS}, "
                             f"got {self.start_heading!r}")
        if not math.isfinite(self.start_heading_angle):
            raise ValueError("Scenario.start_heading_angle must be finite")

    @property
    def paper_row(self) -> str:
        """The Table 1 row this run is compared with."""
        return self.table1_row or self.name


def _build() -> dict[str, Scenario]:
    big: dict[str, Any] = dict(a_i=8.0, a_f=8.0, b_i=10.0, b_f=10.0)
    small: dict[str, Any] = dict(a_i=1.5, a_f=1.5, b_i=2.0, b_f=2.0)
    ellipse_big = ShapeSchedule(**big, profile="step")
    ellipse_small = ShapeSchedule(**small, profile="step")
    s2 = ShapeSchedule(a_i=10.0, a_f=8.0, b_i=8.0, b_f=10.0, tau=60.0)
    s3 = ShapeSchedule(**big, m_i=2.0, m_f=0.2, tau=60.0)
    s4 = ShapeSchedule(**big, star_offset_i=2.0, star_offset_f=-2.0, star_lobes=STAR_LOBES, tau=60.0)
    e6 = ShapeSchedule(a_i=1.5, a_f=2.0, b_i=2.0, b_f=1.5, tau=60.0)
    e7 = ShapeSchedule(**small, m_i=2.0, m_f=1.5, tau=60.0)
    e8 = ShapeSchedule(**small, star_offset_i=0.5, star_offset_f=-0.5, star_lobes=STAR_LOBES, tau=60.0)
    hw = (0, 1, 2)
    out = [
        Scenario("S1", "random initial positions to an ellipse (a=8 m, b=10 m)", ellipse_big, 21, 120.0, "random"),
        Scenario("S2", "ellipse from horizontal to vertical, eq. (20)", s2, 21, 300.0),
        Scenario("S3", "diamond (m=2) to rounded rectangle (m=1/5), eq. (21)", s3, 21, 300.0),
        Scenario("S4", "rounded star, eqs. (22)-(23)", s4, 21, 300.0),
        Scenario("E1", "S1 with robots 0-2 on hardware", ellipse_big, 21, 120.0, "random", hardware=hw),
        Scenario("E2", "S2 with robots 0-2 on hardware", s2, 21, 300.0, hardware=hw),
        Scenario("E3", "S3 with robots 0-2 on hardware", s3, 21, 300.0, hardware=hw),
        Scenario("E4", "S4 with robots 0-2 on hardware", s4, 21, 300.0, hardware=hw),
        Scenario("E5", "3 hardware robots, random starts to an ellipse (a=1.5 m, b=2 m)",
                 ellipse_small, 3, 120.0, "random", 4.0, hw),
        Scenario("E6", "3 hardware robots, ellipse 1.5x2 m to 2x1.5 m", e6, 3, 300.0, hardware=hw),
        Scenario("E7", "3 hardware robots, m from 2 to 1.5 (paper's value, see docs)", e7, 3, 300.0, hardware=hw),
        Scenario("E8", "3 hardware robots, star with d_o from 0.5 m to -0.5 m", e8, 3, 300.0, hardware=hw),
    ]
    return {s.name: s for s in out}


SCENARIOS: dict[str, Scenario] = _build()

#: Turning rate of the star in ``S4-paper-turning``, rad/s (0.45 rad over the 300 s run).
STAR_TURN_RATE = 0.0015


def _readings() -> dict[str, Scenario]:
    """Readings of what the paper leaves open, as seeded variants (docs/results.md)."""
    s2, s3, s4 = SCENARIOS["S2"], SCENARIOS["S3"], SCENARIOS["S4"]
    turning = replace(s4.schedule, rotation_rate=STAR_TURN_RATE)
    out = [
        replace(s2, name="S2-paper-start", start_heading="random", table1_row="S2",
                description="S2 on the slots with seeded random headings"),
        replace(s2, name="S2-paper-pioneer", backend="pioneer", table1_row="S2",
                description="S2 with every robot on the Pioneer 3-DX emulator (MobileSim)"),
        replace(s3, name="S3-paper-start", start_heading="random", table1_row="S3",
                description="S3 on the slots with seeded random headings"),
        replace(s4, name="S4-paper-turning", schedule=turning, table1_row="S4",
                description=f"S4 with the star turning at {STAR_TURN_RATE} rad/s"),
    ]
    return {s.name: s for s in out}


#: Paper readings: variants of S2-S4 under one reading of an unknown each (docs/results.md).
READINGS: dict[str, Scenario] = _readings()


def get_scenario(name: str) -> Scenario:
    """Look up a preset or a paper reading by name (case-insensitive).

    Raises
    ------
    ValueError
        If the name is unknown; the message lists the known ones.
    """
    key = name.strip().upper()
    if key not in SCENARIOS:
        for reading in READINGS.values():
            if reading.name.upper() == key:
                return reading
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)} "
                         f"or a reading: {', '.join(READINGS)}")
    return SCENARIOS[key]
