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

from .fuzzy import RuleBase
from .kernel import SCALAR, VECTOR, KernelOut, kernel
from .params import ControllerParams, RobotParams
from .shapes import ShapeState

__all__ = ["ControlInput", "Diagnostics", "control_step"]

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
    for v in shape:
        if isinstance(v, tuple):
            if not all(math.isfinite(float(u)) for u in v):
                return False
        elif not math.isfinite(float(v)):
            return False
    return True


def _fin(v: list[float]) -> bool:
    return all(math.isfinite(u) for u in v)


def _row(a: Any) -> list[Any]:
    """First row of an input field as Python values (one ``tolist``, no copies)."""
    if not isinstance(a, np.ndarray):
        a = np.asarray(a)
    r = a.tolist()
    return r[0] if a.ndim > 1 else r


def _step_one(inp: ControlInput, shape: ShapeState, bad: bool, params: ControllerParams,
              robot: RobotParams, rulebase: RuleBase | None) -> tuple[Array, Diagnostics]:
    """One robot on Python floats (the agent's hot path)."""
    q = [float(u) for u in _row(inp.q)]
    phi = float(_row(inp.phi)[0])
    if not (_fin(q) and math.isfinite(phi)):
        q, phi, bad = [0.0, 0.0, 0.0], 0.0, True
    wh = [u if math.isfinite(u) else 0.0 for u in (float(v) for v in _row(inp.wheels))]
    qp = [float(u) for u in _row(inp.q_prev)]
    php = float(_row(inp.phi_prev)[0])
    pv = bool(_row(inp.prev_valid)[0]) and _fin(qp) and math.isfinite(php)
    if not pv:
        qp, php = q, phi
    qn = [float(u) for u in _row(inp.q_next)]
    phn = float(_row(inp.phi_next)[0])
    nv = bool(_row(inp.next_valid)[0]) and _fin(qn) and math.isfinite(phn)
    if not nv:
        qn, phn = q, phi
    ob = [float(u) for u in _row(inp.obstacle)]
    present = _fin(ob)
    if not present:
        ob = [0.0, 0.0]
    try:
        o = kernel(SCALAR, (q[0], q[1], q[2]), (wh[0], wh[1]), phi, (qp[0], qp[1], qp[2]), php,
                   1.0 if pv else 0.0, (qn[0], qn[1], qn[2]), phn, 1.0 if nv else 0.0,
                   (ob[0], ob[1]), present, bad, shape, params, robot, rulebase)
    except (ArithmeticError, ValueError):
        # Python floats raise where numpy would return inf or NaN (e.g. a shape exponent
        # that overflows |cos phi|^m): the same outcome as the guard's, a stop flagged invalid.
        nan = math.nan
        o = KernelOut(wl=0.0, wr=0.0, qd=(nan,) * 3, e2=(nan,) * 3, e3=(nan,) * 3, lam2=(nan,) * 3,
                      lam3=(nan,) * 3, contrib=(nan,) * 3, task1_active=False, saturated=False,
                      invalid=True, raw_peak=math.inf, gain_bounded=False)
    # One buffer for every float output, one for the flags; the fields are views of them.
    f = np.array([[o.wl, o.wr, *o.qd, *o.e2, *o.e3, *o.lam2, *o.lam3, *o.contrib, o.raw_peak]],
                 dtype=float)
    b = np.array([[o.task1_active, o.saturated, o.invalid, o.gain_bounded]], dtype=bool)
    diag = Diagnostics(
        q_d=f[:, 2:5], sigma2_err=f[:, 5:8], sigma3_err=f[:, 8:11], lam2=f[:, 11:14],
        lam3=f[:, 14:17], contrib=f[:, 17:20], task1_active=b[:, 0], saturated=b[:, 1],
        invalid=b[:, 2], raw_peak=f[:, 20], gain_bounded=b[:, 3],
    )
    return f[:, 0:2], diag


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
    bad = False
    if not _shape_finite(shape):
        # A non-finite shape reaches no wheel: every robot stops, flagged invalid.
        shape, bad = _STOP_SHAPE, True
    if np.shape(inp.q)[0] == 1:
        return _step_one(inp, shape, bad, params, robot, rulebase)
    return _step_team(inp, shape, bad, params, robot, rulebase)
