"""Immutable settings of the core: robot geometry and controller parameters.

Public names are spelled out; each field's docstring names the paper symbol it maps to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = [
    "COMPOSITIONS",
    "CONTROLLERS",
    "GAIN_MODES",
    "HEADING_MODES",
    "PAPER_SWITCHES",
    "ControllerParams",
    "RobotParams",
    "controller_preset",
]

COMPOSITIONS = ("paper", "soft", "position_first")
GAIN_MODES = ("fuzzy", "fixed", "oracle")
HEADING_MODES = ("bearing", "axis")


def _check_range(obj: object, name: str, lo: float, hi: float, *, lo_open: bool = False) -> None:
    value = getattr(obj, name)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{type(obj).__name__}.{name} must be a finite number, got {value!r}")
    below = value <= lo if lo_open else value < lo
    if below or value > hi:
        bracket = "(" if lo_open else "["
        raise ValueError(
            f"{type(obj).__name__}.{name} must be in {bracket}{lo}, {hi}], got {value!r}"
        )


@dataclass(frozen=True)
class RobotParams:
    """Geometry and limits of a differential-drive robot (Pioneer 3-DX defaults).

    Attributes
    ----------
    wheel_max_speed : float
        Actuator saturation of each wheel, m/s. ``MaxVelocity 2200`` in ARIA's ``p3dx.p``.
    half_axle : float
        ``l`` of eq. (1): half the distance between the wheels, m. ARIA's ``p3dx.p`` gives
        ``DiffConvFactor 0.0056``; with ARIA's ``omega = (v_R - v_L) / 2 * DiffConvFactor``
        this is ``l = 1 / 0.0056`` mm = 0.1786 m (docs/interpretation.md).
    radius : float
        Footprint radius, m. ``RobotRadius 250`` in ARIA's ``p3dx.p``.
    wheel_radius : float
        Wheel radius, m (195 mm wheel diameter of the P3-DX operations manual). Used only by
        hardware backends that speak in wheel rotation rates.
    """

    wheel_max_speed: float = 2.2
    half_axle: float = 0.1786
    radius: float = 0.25
    wheel_radius: float = 0.0975

    def __post_init__(self) -> None:
        _check_range(self, "wheel_max_speed", 0.0, 20.0, lo_open=True)
        _check_range(self, "half_axle", 0.0, 5.0, lo_open=True)
        _check_range(self, "radius", 0.0, 5.0, lo_open=True)
        _check_range(self, "wheel_radius", 0.0, 5.0, lo_open=True)


#: The on/off departures from the paper besides ``gain_bound`` (fields of ControllerParams).
_SWITCHES = ("task1_smooth", "bearing_gate", "task1_scale", "no_closing", "headway_cap",
             "detour_moving_side", "deadlock_commit")

#: ``--controller paper``: every departure from the paper's method turned off. What stays is
#: the documented fixes of its errors (docs/interpretation.md) and the saturation guard.
#: Each entry is ``field: value``; the table in docs/results.md lists them with their equations.
PAPER_SWITCHES: dict[str, object] = {
    "heading_mode": "bearing",  # eq. (16): heading error wrapped to [-pi, pi)
    "heading_deadband": 0.0,  # eq. (16)-(17): no fade of the heading row near the slot
    "task1_smooth": False,  # eq. (8): H_1 = I within collision_activation, 0 beyond
    "bearing_gate": False,  # eq. (8)-(10): the bearing row as active as the distance row
    "task1_scale": False,  # eq. (6): Lambda_1 as set
    "no_closing": False,  # eq. (8): no cut of the forward speed toward the obstacle
    "gain_bound": False,  # section 4: the TS gains alone
    "detour_clearance": 0.0,  # eq. (16): task 2 tracks the slot itself
    "barrier_rate": 0.0,  # no closing-speed barrier
    "deadlock_turn": 0.0,  # eq. (8): the dropped lateral part stays dropped
    "approach_gain": 0.0,  # section 4: the TS gains alone, also far from the slot
    "reach_period": 0.0,  # no bound on the forward speed near a robot
    "deadlock_commit": False,  # (moot: deadlock_turn is 0)
    "headway_cap": False,  # (moot: task1_smooth is off) no headway to cap
    "detour_moving_side": False,  # (moot: detour_clearance is 0) no detour to side
    "composition": "paper",  # eq. (8) as written
    "gains": "fuzzy",  # section 4
}

#: Named presets of ControllerParams (``--controller``).
CONTROLLERS = ("default", "paper")


@dataclass(frozen=True)
class ControllerParams:
    """Parameters of the NSB controller (section 3 of the seed paper).

    Attributes
    ----------
    collision_distance : float
        ``d_TOL`` of eq. (9), m: sigma1's distance component is 0.5 here.
    collision_activation : float
        Task 1 acts only for a closest robot nearer than this, m, plus the headway term
        (smooth activation; docs/interpretation.md).
    collision_headway : float
        Time, s, by which the activation distance grows with the closing speed that the
        lower-priority tasks would produce.
    collision_angle : float
        ``a_TOL`` of eq. (9), rad, applied to the absolute relative bearing.
    sigmoid_gain_distance : float
        ``k_s1`` of eq. (9), 1/m.
    sigmoid_gain_angle : float
        ``k_s2`` of eq. (9), 1/rad.
    collision_gain : float
        ``lambda_1`` (both components), 1/s.
    tracking_gain_max : float
        Upper bound of the adapted ``lambda_2`` components (and the fixed gain), 1/s.
    sync_gain_max : float
        Upper bound of the adapted ``lambda_3`` components, 1/s.
    gain_min : float
        Lower bound of every adapted gain, 1/s (Lambda stays positive definite).
    fixed_gain : float
        Gain used by ``gains="fixed"`` for lambda_2 and lambda_3, 1/s.
    scale_floor : float
        Guard of the scaling ``A^-1`` of eqs. (12)-(19): ``|cos(phi)|^m`` and ``|sin(phi)|^m``
        are floored at this value before they are inverted.
    heading_deadband : float
        Distance to the slot, m, below which sigma2's heading component fades out
        (``w(d) = d^2 / (d^2 + heading_deadband^2)``); the bearing is undefined at d = 0.
    heading_mode : str
        ``"bearing"``: heading error to the bearing of the slot (eq. 16). ``"axis"``: the same,
        wrapped to (-pi/2, pi/2] so that the robot may reverse onto a slot behind it.
    composition : str
        ``"paper"`` (eq. 8 as written), ``"soft"`` (N2 = I - soft_alpha * P2), or
        ``"position_first"`` (sigma2's position at priority 2, then heading and sigma3).
    soft_alpha : float
        Weight of task 2's projector in the ``"soft"`` composition; 1 is the paper.
    gains : str
        ``"fuzzy"`` (TS adaptation, section 4), ``"fixed"`` or ``"oracle"`` (the teacher of the
        fuzzy identification).
    saturation_margin : float
        The oracle keeps predicted wheel speeds below ``margin * wheel_max_speed``.
    detour_clearance : float
        Local-minimum escape (``kernel_task1.detour``): distance of the waypoint beside
        the closest robot, m; 0 turns the escape off (the paper's controller).
    detour_start : float
        The escape starts blending in at this distance from the closest robot, m, and is
        full at ``collision_activation``.
    barrier_rate : float
        Closing-speed barrier on the closest robot, 1/s: the realised speed toward it is at
        most ``barrier_rate * (d - d_contact)``, with ``d_contact`` two footprint radii plus
        ``barrier_margin``; 0 turns the barrier off.
    barrier_margin : float
        Clearance added to the footprint contact distance, m.
    deadlock_turn : float
        Deadlock resolution (beyond the paper; swarm_agent/core/deadlock.py), 1/s: where
        task 1 acts, the part of the composed velocity that closes in is turned into the
        obstacle's tangent (on the side it passes, right when head on) and the robot turns
        toward the result at this gain times the angle to it; 0 turns it off (eq. 8 as
        written: the lateral part is dropped).
    reach_period : float
        The reach bound (beyond the paper; issue 28), s: near the closest robot, at distance
        ``d``, the forward speed is at most ``max(barrier_margin, d - d_contact) / (2 T)``, so
        that in one control period ``T`` no two robots close by more than the barrier's
        margin beyond their contact distance, whichever robot each one senses (only the
        closest is). Set it to the control period; 0 turns it off.
    deadlock_commit : bool
        Of the two branches of the deadlock term's turn (``axis`` mode), the one the robot
        already turns along, read from its current wheel speeds where ``|v_L - v_R|`` is
        above ``deadlock.COMMIT_TURN``, else the composed command's (beyond the paper;
        issue 28, seeds 1 and 81: a spin in place that reversed every step). False: always
        the composed command's turn.
    approach_gain : float
        Floor of ``Lambda_2``, 1/s, where the tracked point is more than 1 m away (ramped in
        from 0.5 m; swarm_agent/core/deadlock.py): the TS system answers ``gain_min`` for
        scaled errors beyond its universe, and the robot creeps (beyond the paper). 0: the
        TS gains alone.
    headway_cap : bool
        The headway term of ``task1_smooth`` takes the candidate's closing speed scaled under
        ``saturation_margin * wheel_max_speed``, as the feasibility bound will scale the
        candidate (beyond the paper; issue 28: an unbounded candidate of 10 m/s switched
        task 1 on 6 m away and off at the next step). False: the candidate's closing speed as
        it is (aea3b5d's law, under which the shipped rule base was identified).
    detour_moving_side : bool
        The detour passes the closest robot on the slot's side only where the slot is more
        than 45 degrees off the line to it; within that band on the side the robot already
        moves to (its current wheel speeds), the slot's side when it stands still (beyond
        the paper; issue 28, the closest-robot flicker of seeds 27 and 53). False: the
        slot's side everywhere, right when straight behind (aea3b5d's law).
    task1_smooth : bool
        Smooth activation of task 1 (beyond the paper): rows fully on at ``d_TOL``, off
        beyond ``collision_activation + collision_headway * closing``, smoothstep between.
        False: the paper's task 1 with the one fix its trap needs (an inactive task must not
        block the lower ones): both rows on (H_1 = I) where the closest robot is nearer than
        ``collision_activation``, off beyond, no headway.
    bearing_gate : bool
        The bearing row of task 1 binds only while its own error ``1 - sigma1b`` is large and
        the lower tasks close in on the obstacle (beyond the paper). False: the row is as
        active as the distance row (eq. 8 as written).
    task1_scale : bool
        ``Lambda_1`` is scaled down where task 1 alone would exceed
        ``saturation_margin * wheel_max_speed`` (beyond the paper). False: ``lambda_1`` as set.
    no_closing : bool
        Realisability correction (beyond the paper): where task 1 is active and the command
        drives toward the obstacle, the forward speed is cut by ``1 - h * ahead``. False: the
        first two entries of eq. (8)'s ``phi_dot`` as they are.
    gain_bound : bool
        Feasibility bound on the adapted gains (beyond the paper): where the fuzzy (or fixed)
        gains would compose a command above ``saturation_margin * wheel_max_speed``, both
        Lambda_2 and Lambda_3 are scaled by the largest common factor that keeps it inside
        (closed form: the command is affine in that factor). Counted as ``gain_bounded``.
        False: the paper's TS gains alone, which the saturation guard then clips.
    """

    collision_distance: float = 0.55
    collision_activation: float = 0.65
    collision_headway: float = 0.6
    collision_angle: float = math.pi / 4
    sigmoid_gain_distance: float = 12.0
    sigmoid_gain_angle: float = 6.0
    collision_gain: float = 4.0
    tracking_gain_max: float = 2.0
    sync_gain_max: float = 1.0
    gain_min: float = 0.05
    fixed_gain: float = 1.0
    scale_floor: float = 0.05
    heading_deadband: float = 0.05
    heading_mode: str = "axis"
    composition: str = "paper"
    soft_alpha: float = 0.5
    gains: str = "fuzzy"
    saturation_margin: float = 0.9
    detour_clearance: float = 1.5
    detour_start: float = 2.5
    barrier_rate: float = 2.0
    barrier_margin: float = 0.02
    deadlock_turn: float = 2.0
    reach_period: float = 0.05
    approach_gain: float = 0.3
    gain_bound: bool = True
    deadlock_commit: bool = True
    headway_cap: bool = True
    detour_moving_side: bool = True
    task1_smooth: bool = True
    bearing_gate: bool = True
    task1_scale: bool = True
    no_closing: bool = True

    def __post_init__(self) -> None:
        _check_range(self, "collision_distance", 0.0, 50.0, lo_open=True)
        _check_range(self, "collision_activation", self.collision_distance, 100.0, lo_open=True)
        _check_range(self, "collision_headway", 0.0, 60.0)
        _check_range(self, "collision_angle", 0.0, math.pi)
        for name in ("sigmoid_gain_distance", "sigmoid_gain_angle"):
            _check_range(self, name, 0.0, 1e3, lo_open=True)
        for name in ("collision_gain", "tracking_gain_max", "sync_gain_max", "fixed_gain"):
            _check_range(self, name, 0.0, 1e3)
        _check_range(self, "gain_min", 0.0, min(self.tracking_gain_max, self.sync_gain_max))
        _check_range(self, "scale_floor", 0.0, 1.0, lo_open=True)
        _check_range(self, "heading_deadband", 0.0, 10.0)
        _check_range(self, "soft_alpha", 0.0, 1.0)
        _check_range(self, "saturation_margin", 0.0, 1.0, lo_open=True)
        _check_range(self, "detour_clearance", 0.0, 100.0)
        _check_range(self, "barrier_rate", 0.0, 1e3)
        _check_range(self, "barrier_margin", 0.0, 10.0)
        _check_range(self, "deadlock_turn", 0.0, 100.0)
        _check_range(self, "reach_period", 0.0, 10.0)
        _check_range(self, "approach_gain", 0.0, self.tracking_gain_max)
        for name in ("gain_bound", *_SWITCHES):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"ControllerParams.{name} must be true or false, got {getattr(self, name)!r}"
                )
        _check_range(self, "detour_start", self.collision_activation, 200.0, lo_open=True)
        for name, allowed in (
            ("heading_mode", HEADING_MODES),
            ("composition", COMPOSITIONS),
            ("gains", GAIN_MODES),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"ControllerParams.{name} must be one of {allowed}, got {getattr(self, name)!r}"
                )

    def replace(self, **changes: object) -> ControllerParams:
        """Return a copy with some fields changed (validated again)."""
        known = {f.name for f in fields(self)}
        unknown = set(changes) - known
        if unknown:
            raise ValueError(f"unknown ControllerParams field(s): {sorted(unknown)}")
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return ControllerParams(**values)


def controller_preset(name: str, **changes: object) -> ControllerParams:
    """The named controller (``"default"`` or ``"paper"``), with ``changes`` applied on top.

    Raises
    ------
    ValueError
        For an unknown name or field, or a value out of range.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {name!r}")
    base: dict[str, object] = dict(PAPER_SWITCHES) if name == "paper" else {}
    base.update(changes)
    return ControllerParams().replace(**base)
