"""Generalised superellipse with time-varying parameters, eqs. (11), (20)-(23).

A :class:`ShapeSchedule` is a pure description of how the formation's parameters move in
time (what the shape server publishes); :func:`shape_state` evaluates it at ``t`` together
with the analytic time derivatives, and :func:`slots` places robots on the boundary.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    Array = NDArray[np.float64]
else:
    Array = Any

__all__ = [
    "PROFILES",
    "ShapeSchedule",
    "ShapeState",
    "SlotSet",
    "min_slot_spacing",
    "shape_state",
    "signed_power",
    "slot_angles",
    "slots",
]

PROFILES = ("exp", "linear", "step")


def signed_power(x: Array, m: Array | float) -> Array:
    """Return ``sign(x) * |x|**m``, the real reading of eq. (11)'s powers.

    Parameters
    ----------
    x : ndarray
        Base, usually ``cos(phi)`` or ``sin(phi)``.
    m : float or ndarray
        Exponent, positive.

    Returns
    -------
    ndarray
        The signed power; zero where ``x`` is zero.
    """
    import numpy as np

    return np.sign(x) * np.abs(x) ** m


@dataclass(frozen=True)
class ShapeSchedule:
    """Time-varying superellipse parameters, eqs. (20)-(23).

    Every parameter moves from its initial (``*_i``) to its final (``*_f``) value with the
    same profile: ``"exp"`` is ``1 - exp(-(t - t0) / tau)`` (eqs. 20, 21, 23), ``"linear"`` a
    ramp of ``tau`` seconds, ``"step"`` the final value at once. Before ``t0`` the initial
    values hold.

    Attributes
    ----------
    a_i, a_f, b_i, b_f : float
        Radii along the shape's x and y axes, m.
    m_i, m_f : float
        Exponent of eq. (11); m > 1 gives a diamond, m < 1 a rounded rectangle.
    star_offset_i, star_offset_f : float
        ``d_oi`` and ``d_of`` of eq. (23), m.
    star_lobes : int
        ``k`` in ``beta = k * phi`` of eq. (22); 0 turns the star off.
    tau : float
        Time constant (``"exp"``) or ramp length (``"linear"``), s.
    t0 : float
        Start of the transition, s.
    profile : str
        One of ``"exp"``, ``"linear"``, ``"step"``.
    center_x, center_y : float
        Centre at ``t0``, m (beyond the paper).
    center_vx, center_vy : float
        Constant velocity of the centre, m/s (beyond the paper).
    rotation : float
        Rotation of the shape at ``t0``, rad (beyond the paper).
    rotation_rate : float
        Constant rotation rate, rad/s (beyond the paper).
    """

    a_i: float = 8.0
    a_f: float = 8.0
    b_i: float = 10.0
    b_f: float = 10.0
    m_i: float = 1.0
    m_f: float = 1.0
    star_offset_i: float = 0.0
    star_offset_f: float = 0.0
    star_lobes: int = 0
    tau: float = 60.0
    t0: float = 0.0
    profile: str = "exp"
    center_x: float = 0.0
    center_y: float = 0.0
    center_vx: float = 0.0
    center_vy: float = 0.0
    rotation: float = 0.0
    rotation_rate: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "profile":
                if v not in PROFILES:
                    raise ValueError(f"ShapeSchedule.profile must be one of {PROFILES}, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"ShapeSchedule.{f.name} must be a finite number, got {v!r}")
        for name in ("a_i", "a_f", "b_i", "b_f"):  # 1e7 m: a preset scaled for 10^6 robots fits
            if not 0.0 < getattr(self, name) <= 1e7:
                raise ValueError(f"ShapeSchedule.{name} must be in (0, 1e7] m, got {getattr(self, name)!r}")
        for name in ("m_i", "m_f"):
            if not 0.05 <= getattr(self, name) <= 20.0:
                raise ValueError(f"ShapeSchedule.{name} must be in [0.05, 20], got {getattr(self, name)!r}")
        pairs = (("a_i", "star_offset_i"), ("a_f", "star_offset_f"), ("b_i", "star_offset_i"), ("b_f", "star_offset_f"))
        for a, d in pairs:
            if abs(getattr(self, d)) >= getattr(self, a):
                raise ValueError(f"ShapeSchedule.|{d}| must be below {a} so that radii stay positive")
        if not isinstance(self.star_lobes, int) or not 0 <= self.star_lobes <= 64:
            raise ValueError(f"ShapeSchedule.star_lobes must be an integer in [0, 64], got {self.star_lobes!r}")
        if not 0.0 < self.tau <= 1e7:
            raise ValueError(f"ShapeSchedule.tau must be in (0, 1e7] s, got {self.tau!r}")
        for name in ("center_vx", "center_vy"):
            if abs(getattr(self, name)) > 10.0:
                raise ValueError(f"ShapeSchedule.{name} must be within +-10 m/s")
        if abs(self.rotation_rate) > 1.0:
            raise ValueError("ShapeSchedule.rotation_rate must be within +-1 rad/s")

    def to_dict(self) -> dict[str, Any]:
        """Return the schedule as a plain dict (for JSON and msgpack)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ShapeSchedule:
        """Build a schedule from a dict, rejecting unknown keys."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown ShapeSchedule field(s): {sorted(unknown)}")
        return cls(**data)


class ShapeState(NamedTuple):
    """Shape parameters and their time derivatives at one instant."""

    t: float
    a: float
    b: float
    m: float
    star_offset: float
    star_lobes: int
    center: tuple[float, float]
    rotation: float
    a_dot: float
    b_dot: float
    m_dot: float
    star_offset_dot: float
    center_dot: tuple[float, float]
    rotation_rate: float


def _blend(s: ShapeSchedule, t: float) -> tuple[float, float]:
    """Fraction of the transition done at ``t``, and its time derivative."""
    dt = t - s.t0
    if dt < 0.0:
        return 0.0, 0.0
    if s.profile == "exp":
        e = math.exp(-dt / s.tau)
        return 1.0 - e, e / s.tau
    if s.profile == "linear":
        return (dt / s.tau, 1.0 / s.tau) if dt < s.tau else (1.0, 0.0)
    return 1.0, 0.0


def shape_state(schedule: ShapeSchedule, t: float) -> ShapeState:
    """Evaluate a schedule and its analytic rates at time ``t``.

    Parameters
    ----------
    schedule : ShapeSchedule
        The formation's schedule.
    t : float
        Time, s.

    Returns
    -------
    ShapeState
        Values and time derivatives. Eqs. (20), (21), (23) of the seed paper.
    """
    f, fd = _blend(schedule, t)
    s = schedule

    def lerp(i: float, fin: float) -> tuple[float, float]:
        return i + (fin - i) * f, (fin - i) * fd

    a, a_dot = lerp(s.a_i, s.a_f)
    b, b_dot = lerp(s.b_i, s.b_f)
    m, m_dot = lerp(s.m_i, s.m_f)
    d, d_dot = lerp(s.star_offset_i, s.star_offset_f)
    el = t - s.t0
    center = (s.center_x + s.center_vx * el, s.center_y + s.center_vy * el)
    return ShapeState(
        t=t, a=a, b=b, m=m, star_offset=d, star_lobes=s.star_lobes, center=center,
        rotation=s.rotation + s.rotation_rate * el, a_dot=a_dot, b_dot=b_dot, m_dot=m_dot,
        star_offset_dot=d_dot, center_dot=(s.center_vx, s.center_vy),
        rotation_rate=s.rotation_rate,
    )


def slot_angles(n: int) -> Array:
    """Fixed slot angles ``phi_i = 2 pi i / n`` for robots ``0 .. n-1``.

    Parameters
    ----------
    n : int
        Team size, at least 1.

    Returns
    -------
    ndarray of shape (n,)
        Angles, rad, counter-clockwise as the paper's robot indices.
    """
    import numpy as np

    if n < 1:
        raise ValueError(f"team size must be at least 1, got {n}")
    return 2.0 * np.pi * np.arange(n) / n


class SlotSet(NamedTuple):
    """Slots on the boundary and the quantities the task functions need.

    Attributes
    ----------
    pos, vel : ndarray of shape (n, 2)
        World position and its time derivative ``p_d``, ``dp_d/dt``.
    theta : ndarray of shape (n,)
        Desired orientation of eq. (11): ``phi + rotation``.
    theta_dot : ndarray of shape (n,)
        Its time derivative.
    scale : ndarray of shape (n, 2)
        Guarded signed powers ``[C, S]`` of eq. (11) used as ``A^-1 = diag(1/C, 1/S, 1)``.
    scale_dot : ndarray of shape (n, 2)
        Their time derivatives (zero where the guard holds the value).
    rotation : float
        Rotation of the shape frame, rad; ``rotation_rate`` its rate.
    """

    pos: Array
    vel: Array
    theta: Array
    theta_dot: Array
    scale: Array
    scale_dot: Array
    rotation: float
    rotation_rate: float


def slots(state: ShapeState, phi: Array, *, scale_floor: float) -> SlotSet:
    """Place slots at fixed angles on the boundary, eq. (11) with the star of eq. (22).

    Parameters
    ----------
    state : ShapeState
        Shape at the current time.
    phi : ndarray of shape (n,)
        Slot angles, rad.
    scale_floor : float
        Floor of ``|C|`` and ``|S|`` before inversion (the guard of ``A^-1``).

    Returns
    -------
    SlotSet
        Positions, velocities, orientations and scalings.

    Notes
    -----
    .. math:: p_d = c + R(\\psi) [C(a + d_o\\cos k\\phi),\\ S(b + d_o\\cos k\\phi)],
              \\quad C = \\mathrm{sgn}(\\cos\\phi)|\\cos\\phi|^m

    The guard replaces ``C`` by ``sgn(C) max(|C|, floor)`` (sign of 0 taken as +1) in
    ``A^-1`` only; the slot position uses the true ``C``.
    """
    import numpy as np

    phi = np.asarray(phi, dtype=float)
    cph, sph = np.cos(phi), np.sin(phi)
    m = state.m
    C = signed_power(cph, m)
    S = signed_power(sph, m)
    with np.errstate(divide="ignore"):
        lc = np.where(cph != 0.0, np.log(np.abs(cph)), 0.0)
        ls = np.where(sph != 0.0, np.log(np.abs(sph)), 0.0)
    C_dot = C * lc * state.m_dot
    S_dot = S * ls * state.m_dot
    star = np.cos(state.star_lobes * phi) if state.star_lobes else np.zeros_like(phi)
    a_eff = state.a + state.star_offset * star
    b_eff = state.b + state.star_offset * star
    a_eff_dot = state.a_dot + state.star_offset_dot * star
    b_eff_dot = state.b_dot + state.star_offset_dot * star
    local = np.stack([C * a_eff, S * b_eff], axis=-1)
    local_dot = np.stack([C_dot * a_eff + C * a_eff_dot, S_dot * b_eff + S * b_eff_dot], axis=-1)
    cr, sr = math.cos(state.rotation), math.sin(state.rotation)
    R = np.array([[cr, -sr], [sr, cr]])
    R_dot = state.rotation_rate * np.array([[-sr, -cr], [cr, -sr]])
    pos = np.asarray(state.center) + local @ R.T
    vel = np.asarray(state.center_dot) + local @ R_dot.T + local_dot @ R.T

    def guard(v: Array, v_dot: Array) -> tuple[Array, Array]:
        sign = np.where(v < 0.0, -1.0, 1.0)
        held = np.abs(v) < scale_floor
        return np.where(held, sign * scale_floor, v), np.where(held, 0.0, v_dot)

    Cg, Cg_dot = guard(C, C_dot)
    Sg, Sg_dot = guard(S, S_dot)
    return SlotSet(
        pos=pos,
        vel=vel,
        theta=phi + state.rotation,
        theta_dot=np.full_like(phi, state.rotation_rate),
        scale=np.stack([Cg, Sg], axis=-1),
        scale_dot=np.stack([Cg_dot, Sg_dot], axis=-1),
        rotation=state.rotation,
        rotation_rate=state.rotation_rate,
    )


def min_slot_spacing(state: ShapeState, n: int) -> float:
    """Smallest distance between neighbouring slots of an ``n``-robot team, m."""
    import numpy as np

    if n < 2:
        return math.inf
    p = slots(state, slot_angles(n), scale_floor=1e-9).pos
    return float(np.min(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1)))
