"""The decentralized NSB controller: one function for one robot or a whole team.

:func:`control_step` implements the loop of the paper's Fig. 2 for a batch of robots: it
evaluates the three task functions and their Jacobians, adapts ``Lambda_2`` and
``Lambda_3`` (TS fuzzy, fixed, or the oracle that teaches the fuzzy system), composes the
task velocities with eq. (8) and passes the result through the saturation guard. The agent
process calls it with ``n = 1``, the in-process simulator with the team.

The algebra is the closed-form kernel of :mod:`.kernel`, run on Python floats for one robot
and on numpy columns for a team. The ``position_first`` ablation (a 4-row task 3) runs
through the generic :func:`.reference.reference_control_step`, which is also the oracle the
tests compare the kernel against.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from . import jit
from ._kernel_scalar import kernel as scalar_kernel
from .fuzzy import RuleBase
from .kernel import VECTOR, KernelOut, kernel
from .params import ControllerParams, RobotParams
from .shapes import ShapeState

__all__ = ["ControlInput", "Diagnostics", "KernelOut", "control_step", "control_step_one"]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

class ControlInput(NamedTuple):
    """What one robot knows at a control instant (batched over robots).

    Attributes
    ----------
    q : ndarray of shape (n, 3)
        Own pose ``[x, y, theta]``.
    wheels : ndarray of shape (n, 2)
        Own current wheel speeds ``[v_L, v_R]``, m/s (input of the fuzzy systems).
    phi : ndarray of shape (n,)
        Own slot angle.
    q_prev, q_next : ndarray of shape (n, 3)
        Poses of the two ring neighbours (robots ``i-1`` and ``i+1``).
    phi_prev, phi_next : ndarray of shape (n,)
        Their slot angles.
    prev_valid, next_valid : ndarray of shape (n,) of bool
        Whether each neighbour's data is fresh.
    obstacle : ndarray of shape (n, 2)
        Closest sensed robot, NaN where none.
    """

    q: Array
    wheels: Array
    phi: Array
    q_prev: Array
    phi_prev: Array
    prev_valid: BoolArray
    q_next: Array
    phi_next: Array
    next_valid: BoolArray
    obstacle: Array


class Diagnostics(NamedTuple):
    """Per-robot diagnostics of one control step.

    Attributes
    ----------
    q_d : ndarray of shape (n, 3)
        Slot pose ``[x_d, y_d, theta_d]``.
    sigma2_err, sigma3_err : ndarray of shape (n, 3)
        ``sigma_tilde_2`` and ``sigma_tilde_3``.
    lam2, lam3 : ndarray of shape (n, 3)
        Gains used.
    contrib : ndarray of shape (n, 3)
        Norm of each task's wheel contribution after projection, m/s.
    task1_active : ndarray of shape (n,) of bool
        Collision avoidance acted.
    saturated : ndarray of shape (n,) of bool
        The guard scaled the command down.
    invalid : ndarray of shape (n,) of bool
        Input or output was not finite; the command is a stop.
    gain_bounded : ndarray of shape (n,) of bool
        The feasibility bound scaled the adapted gains down (``params.gain_bound``).
    raw_peak : ndarray of shape (n,)
        ``max(|v_L|, |v_R|)`` before the guard, m/s.
    """

    q_d: Array
    sigma2_err: Array
    sigma3_err: Array
    lam2: Array
    lam3: Array
    contrib: Array
    task1_active: BoolArray
    saturated: BoolArray
    invalid: BoolArray
    raw_peak: Array
    gain_bounded: BoolArray


#: What a non-finite shape is replaced with: every robot stops, flagged invalid.
_STOP_SHAPE = ShapeState(t=0.0, a=1.0, b=1.0, m=1.0, star_offset=0.0, star_lobes=0, center=(0.0, 0.0),
                         rotation=0.0, a_dot=0.0, b_dot=0.0, m_dot=0.0, star_offset_dot=0.0,
                         center_dot=(0.0, 0.0), rotation_rate=0.0)


def _shape_finite(shape: ShapeState) -> bool:
    """Every field finite: ``0 * x`` is 0 for a finite ``x`` and NaN for inf or NaN."""
    s = shape
    try:
        z = (0.0 * s.t + 0.0 * s.a + 0.0 * s.b + 0.0 * s.m + 0.0 * s.star_offset
             + 0.0 * s.star_lobes + 0.0 * s.center[0] + 0.0 * s.center[1] + 0.0 * s.rotation
             + 0.0 * s.a_dot + 0.0 * s.b_dot + 0.0 * s.m_dot + 0.0 * s.star_offset_dot
             + 0.0 * s.center_dot[0] + 0.0 * s.center_dot[1] + 0.0 * s.rotation_rate)
    except (TypeError, IndexError, OverflowError):
        return False
    return bool(z == 0.0)


_NAN3 = (math.nan, math.nan, math.nan)
#: The kernel's result for a step that raised: a stop, flagged invalid.
_FAILED = KernelOut(wl=0.0, wr=0.0, qd=_NAN3, e2=_NAN3, e3=_NAN3, lam2=_NAN3, lam3=_NAN3,
                    contrib=_NAN3, task1_active=False, saturated=False, invalid=True,
                    raw_peak=math.inf, gain_bounded=False)


def _pose(v: Any) -> tuple[float, float, float] | None:
    """``(x, y, theta)`` as floats, or None if not three finite numbers."""
    try:
        x, y, th = float(v[0]), float(v[1]), float(v[2])
    except (TypeError, ValueError, IndexError):
        return None
    if x - x == 0.0 and y - y == 0.0 and th - th == 0.0:  # all finite
        return x, y, th
    return None


def _angle(v: Any) -> float | None:
    try:
        a = float(v)
    except (TypeError, ValueError):
        return None
    return a if a - a == 0.0 else None


def control_step_one(
    q: Any,
    wheels: Any,
    phi: Any,
    prev: tuple[Any, Any] | None,
    nxt: tuple[Any, Any] | None,
    obstacle: Any,
    shape: ShapeState,
    *,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None = None,
) -> KernelOut:
    """One robot on Python floats: the agent's hot path, no arrays in or out.

    Same step as :func:`control_step` for ``n = 1`` (``control_step`` calls this).

    Parameters
    ----------
    q, wheels, phi
        Own pose ``(x, y, theta)``, wheel speeds ``(v_L, v_R)`` in m/s and slot angle.
    prev, nxt
        ``(pose, phi)`` of each ring neighbour, or None where its data is not fresh.
    obstacle
        ``(x, y)`` of the closest sensed robot, or None.
    shape, params, robot, rulebase
        As for :func:`control_step`.

    Returns
    -------
    KernelOut
        Floats; ``wl``, ``wr`` are always finite and within ``robot.wheel_max_speed``. Any
        non-finite input gives a stop flagged ``invalid`` (a non-finite neighbour or obstacle
        is treated as absent).
    """
    if params.gains == "fuzzy" and rulebase is None:
        raise ValueError("gains='fuzzy' needs a rulebase")
    if params.composition == "position_first":
        inp = _one_input(q, wheels, phi, prev, nxt, obstacle)
        wh, d = control_step(inp, shape, params=params, robot=robot, rulebase=rulebase)
        return _kernel_out(wh, d)
    bad = False
    if not _shape_finite(shape):
        shape, bad = _STOP_SHAPE, True
    own = _pose(q)
    ph = _angle(phi)
    if own is None or ph is None:
        own, ph, bad = (0.0, 0.0, 0.0), 0.0, True
    try:
        vl, vr = float(wheels[0]), float(wheels[1])
    except (TypeError, ValueError, IndexError):
        vl = vr = math.nan
    vl = vl if vl - vl == 0.0 else 0.0
    vr = vr if vr - vr == 0.0 else 0.0
    qp = qn = None
    php = phn = None
    if prev is not None:
        qp, php = _pose(prev[0]), _angle(prev[1])
    if nxt is not None:
        qn, phn = _pose(nxt[0]), _angle(nxt[1])
    pv = qp is not None and php is not None
    nv = qn is not None and phn is not None
    if not pv:
        qp, php = own, ph
    if not nv:
        qn, phn = own, ph
    ob = (0.0, 0.0)
    present = False
    if obstacle is not None:
        try:
            ox, oy = float(obstacle[0]), float(obstacle[1])
        except (TypeError, ValueError, IndexError):
            ox = oy = math.nan
        if ox - ox == 0.0 and oy - oy == 0.0:
            ob, present = (ox, oy), True
    try:
        return scalar_kernel(own, (vl, vr), ph, qp, php, 1.0 if pv else 0.0, qn, phn,  # type: ignore[arg-type]
                             1.0 if nv else 0.0, ob, present, bad, shape, params, robot, rulebase)
    except (ArithmeticError, ValueError):
        # Python floats raise where numpy would return inf or NaN (e.g. a shape exponent
        # that overflows |cos phi|^m): the same outcome as the guard's, a stop flagged invalid.
        return _FAILED


def _one_input(q: Any, wheels: Any, phi: Any, prev: tuple[Any, Any] | None,
               nxt: tuple[Any, Any] | None, obstacle: Any) -> ControlInput:
    def nb(v: tuple[Any, Any] | None) -> tuple[Array, Array, BoolArray]:
        if v is None:
            return np.full((1, 3), np.nan), np.full(1, np.nan), np.zeros(1, bool)
        return (np.asarray(v[0], dtype=float).reshape(1, 3), np.asarray([v[1]], dtype=float),
                np.ones(1, bool))
    (qp, php, pv), (qn, phn, nv) = nb(prev), nb(nxt)
    ob = np.full((1, 2), np.nan) if obstacle is None else np.asarray(obstacle, dtype=float).reshape(1, 2)
    return ControlInput(q=np.asarray(q, dtype=float).reshape(1, 3),
                        wheels=np.asarray(wheels, dtype=float).reshape(1, 2),
                        phi=np.asarray([phi], dtype=float), q_prev=qp, phi_prev=php, prev_valid=pv,
                        q_next=qn, phi_next=phn, next_valid=nv, obstacle=ob)


def _kernel_out(wheels: Array, d: Diagnostics) -> KernelOut:
    def t3(a: Array) -> tuple[float, float, float]:
        r = a[0].tolist()
        return r[0], r[1], r[2]
    return KernelOut(wl=float(wheels[0, 0]), wr=float(wheels[0, 1]), qd=t3(d.q_d),
                     e2=t3(d.sigma2_err), e3=t3(d.sigma3_err), lam2=t3(d.lam2), lam3=t3(d.lam3),
                     contrib=t3(d.contrib), task1_active=bool(d.task1_active[0]),
                     saturated=bool(d.saturated[0]), invalid=bool(d.invalid[0]),
                     raw_peak=float(d.raw_peak[0]), gain_bounded=bool(d.gain_bounded[0]))


def _row(a: Any) -> list[Any]:
    """First row of an input field as Python values (one ``tolist``, no copies)."""
    if not isinstance(a, np.ndarray):
        a = np.asarray(a)
    r = a.tolist()
    return r[0] if a.ndim > 1 else r


def _step_one(inp: ControlInput, params: ControllerParams, robot: RobotParams,
              rulebase: RuleBase | None, shape: ShapeState) -> tuple[Array, Diagnostics]:
    """One robot given as arrays: :func:`control_step_one` on the first rows."""
    prev = (_row(inp.q_prev), _row(inp.phi_prev)[0]) if _row(inp.prev_valid)[0] else None
    nxt = (_row(inp.q_next), _row(inp.phi_next)[0]) if _row(inp.next_valid)[0] else None
    o = control_step_one(_row(inp.q), _row(inp.wheels), _row(inp.phi)[0], prev, nxt,
                         _row(inp.obstacle), shape, params=params, robot=robot, rulebase=rulebase)
    # One buffer for every float output, one for the flags; the fields are views of them.
    f = np.array([[o.wl, o.wr, *o.qd, *o.e2, *o.e3, *o.lam2, *o.lam3, *o.contrib, o.raw_peak]],
                 dtype=float)
    b = np.array([[o.task1_active, o.saturated, o.invalid, o.gain_bounded]], dtype=bool)
    return _unpack(f, b)


def _unpack(f: Array, b: BoolArray) -> tuple[Array, Diagnostics]:
    """Wheels and diagnostics as views of the packed outputs.

    ``f`` (n, 21): wheels, q_d, sigma2, sigma3, lam2, lam3, contrib, raw_peak; ``b`` (n, 4):
    task1_active, saturated, invalid, gain_bounded (the layout of :mod:`.jit` too).
    """
    return f[:, 0:2], Diagnostics(
        q_d=f[:, 2:5], sigma2_err=f[:, 5:8], sigma3_err=f[:, 8:11], lam2=f[:, 11:14],
        lam3=f[:, 14:17], contrib=f[:, 17:20], task1_active=b[:, 0], saturated=b[:, 1],
        invalid=b[:, 2], raw_peak=f[:, 20], gain_bounded=b[:, 3])


def _cols(values: tuple[Any, ...], n: int) -> Array:
    out = np.empty((n, len(values)))
    for j, v in enumerate(values):
        out[:, j] = v
    return out


def _step_team(inp: ControlInput, shape: ShapeState, bad_all: bool, params: ControllerParams,
               robot: RobotParams, rulebase: RuleBase | None) -> tuple[Array, Diagnostics]:
    """A team on numpy columns (the in-process simulator)."""
    q = np.asarray(inp.q, dtype=float)
    n = q.shape[0]
    phi = np.asarray(inp.phi, dtype=float)
    ok = np.isfinite(q).all(axis=1) & np.isfinite(phi)
    if not ok.all():
        q = np.where(ok[:, None], q, 0.0)
        phi = np.where(ok, phi, 0.0)
    wheels = np.asarray(inp.wheels, dtype=float)
    if not np.isfinite(wheels).all():
        wheels = np.where(np.isfinite(wheels), wheels, 0.0)

    def neighbour(qn: Any, phin: Any, valid: Any) -> tuple[Array, Array, Array]:
        qn = np.asarray(qn, dtype=float)
        phin = np.asarray(phin, dtype=float)
        v = np.asarray(valid, bool) & np.isfinite(qn).all(axis=1) & np.isfinite(phin)
        if not v.all():
            qn = np.where(v[:, None], qn, q)
            phin = np.where(v, phin, phi)
        return qn, phin, v.astype(float)

    qp, php, pv = neighbour(inp.q_prev, inp.phi_prev, inp.prev_valid)
    qn, phn, nv = neighbour(inp.q_next, inp.phi_next, inp.next_valid)
    ob = np.asarray(inp.obstacle, dtype=float)
    present = np.isfinite(ob).all(axis=1)
    ob = np.where(present[:, None], ob, 0.0)
    bad = np.ones(n, bool) if bad_all else ~ok
    if jit.enabled(False) and jit.supports(rulebase):  # else the numpy columns below
        f, fl = jit.team_step(q, wheels, phi, qp, php, pv, qn, phn, nv, ob, present, bad, shape,
                              params, robot, rulebase)
        return _unpack(f, fl)
    with np.errstate(all="ignore"):
        o = kernel(VECTOR, (q[:, 0], q[:, 1], q[:, 2]), (wheels[:, 0], wheels[:, 1]), phi,
                   (qp[:, 0], qp[:, 1], qp[:, 2]), php, pv, (qn[:, 0], qn[:, 1], qn[:, 2]), phn, nv,
                   (ob[:, 0], ob[:, 1]), present, bad, shape, params, robot, rulebase)
    diag = Diagnostics(
        q_d=_cols(o.qd, n), sigma2_err=_cols(o.e2, n), sigma3_err=_cols(o.e3, n),
        lam2=_cols(o.lam2, n), lam3=_cols(o.lam3, n), contrib=_cols(o.contrib, n),
        task1_active=np.asarray(o.task1_active, bool), saturated=np.asarray(o.saturated, bool),
        invalid=np.asarray(o.invalid, bool), raw_peak=np.asarray(o.raw_peak, float),
        gain_bounded=np.broadcast_to(np.asarray(o.gain_bounded, bool), (n,)).copy(),
    )
    return _cols((o.wl, o.wr), n), diag


def control_step(
    inp: ControlInput,
    shape: ShapeState,
    *,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None = None,
) -> tuple[Array, Diagnostics]:
    """Compute wheel commands for a batch of robots, eqs. (5)-(19) and section 4.

    Parameters
    ----------
    inp : ControlInput
        Each robot's own state, its two neighbours and its closest sensed robot.
    shape : ShapeState
        Formation parameters at the current time.
    params : ControllerParams
        Controller settings (composition, gain mode, task parameters).
    robot : RobotParams
        Geometry and saturation.
    rulebase : RuleBase, optional
        TS rule base; required when ``params.gains == "fuzzy"``.

    Returns
    -------
    wheels : ndarray of shape (n, 2)
        ``[v_L, v_R]`` in m/s, always finite and within ``robot.wheel_max_speed``.
    diag : Diagnostics
        Task errors, gains, contributions and guard flags.
    """
    if params.gains == "fuzzy" and rulebase is None:
        raise ValueError("gains='fuzzy' needs a rulebase")
    if params.composition == "position_first":
        from .reference import reference_control_step

        return reference_control_step(inp, shape, params=params, robot=robot, rulebase=rulebase)
    if np.shape(inp.q)[0] == 1:
        return _step_one(inp, params, robot, rulebase, shape)
    bad = False
    if not _shape_finite(shape):
        # A non-finite shape reaches no wheel: every robot stops, flagged invalid.
        shape, bad = _STOP_SHAPE, True
    return _step_team(inp, shape, bad, params, robot, rulebase)
