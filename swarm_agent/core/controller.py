"""The decentralized NSB controller: one function for one robot or a whole team.

:func:`control_step` implements the loop of the paper's Fig. 2 for a batch of robots: it
evaluates the three task functions and their Jacobians, adapts ``Lambda_2`` and
``Lambda_3`` (TS fuzzy, fixed, or the oracle that teaches the fuzzy system), composes the
task velocities with eq. (8) and passes the result through the saturation guard. The agent
process calls it with ``n = 1``, the in-process simulator with the team.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from .fuzzy import RuleBase
from .kinematics import wheel_map, wheel_map_inv
from .nsb import TaskVelocity, compose, task_velocity
from .params import ControllerParams, RobotParams
from .saturation import saturate
from .shapes import ShapeState, slots
from .tasks import sigma1, sigma2, sigma3

__all__ = ["ControlInput", "Diagnostics", "control_step"]

Array = NDArray[np.float64]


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
    prev_valid: Array
    q_next: Array
    phi_next: Array
    next_valid: Array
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
    raw_peak : ndarray of shape (n,)
        ``max(|v_L|, |v_R|)`` before the guard, m/s.
    """

    q_d: Array
    sigma2_err: Array
    sigma3_err: Array
    lam2: Array
    lam3: Array
    contrib: Array
    task1_active: Array
    saturated: Array
    invalid: Array
    raw_peak: Array


def _finite_rows(a: Array) -> Array:
    return np.all(np.isfinite(a), axis=-1)


def _sanitize(inp: ControlInput) -> tuple[ControlInput, Array]:
    """Replace non-finite inputs so that no NaN reaches the algebra."""
    ok = _finite_rows(inp.q) & np.isfinite(inp.phi)
    q = np.where(ok[:, None], inp.q, 0.0)
    phi = np.where(ok, inp.phi, 0.0)
    pv = np.asarray(inp.prev_valid, bool) & _finite_rows(inp.q_prev) & np.isfinite(inp.phi_prev)
    nv = np.asarray(inp.next_valid, bool) & _finite_rows(inp.q_next) & np.isfinite(inp.phi_next)
    clean = ControlInput(
        q=q,
        wheels=np.where(np.isfinite(inp.wheels), inp.wheels, 0.0),
        phi=phi,
        q_prev=np.where(pv[:, None], inp.q_prev, q),
        phi_prev=np.where(pv, inp.phi_prev, phi),
        prev_valid=pv,
        q_next=np.where(nv[:, None], inp.q_next, q),
        phi_next=np.where(nv, inp.phi_next, phi),
        next_valid=nv,
        obstacle=np.where(_finite_rows(inp.obstacle)[:, None], inp.obstacle, np.nan),
    )
    return clean, ~ok


def _oracle_scale(a: Array, b: Array, vmax: float) -> Array:
    """Largest ``s`` in [0, 1] with ``|a + s b| <= vmax`` on both wheels."""
    s = np.ones(a.shape[0])
    for j in range(2):
        aj, bj = a[:, j], b[:, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            up = np.where(bj > 0.0, (vmax - aj) / bj, np.inf)
            dn = np.where(bj < 0.0, (-vmax - aj) / bj, np.inf)
        s = np.minimum(s, np.minimum(up, dn))
    return np.clip(np.nan_to_num(s, nan=0.0), 0.0, 1.0)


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
    inp, bad = _sanitize(inp)
    n = inp.q.shape[0]
    fl = params.scale_floor
    s_own = slots(shape, inp.phi, scale_floor=fl)
    s_prev = slots(shape, inp.phi_prev, scale_floor=fl)
    s_next = slots(shape, inp.phi_next, scale_floor=fl)
    T1 = sigma1(inp.q, inp.obstacle, params=params)
    T2 = sigma2(inp.q, s_own, params=params)
    T3 = sigma3(inp.q, s_own, inp.q_prev, s_prev, inp.q_next, s_next,
                prev_valid=inp.prev_valid, next_valid=inp.next_valid)
    G = wheel_map(inp.q[:, 2], half_axle=robot.half_axle)
    Gi = wheel_map_inv(inp.q[:, 2], half_axle=robot.half_axle)
    e2, e3 = -T2.sigma, -T3.sigma
    tv1 = task_velocity(T1.J, params.collision_gain * (1.0 - T1.sigma), T1.activation, G, Gi)

    def command(lam2: Array, lam3: Array) -> tuple[Array, Array]:
        rhs2 = -T2.sigma_t + lam2 * e2
        rhs3 = -T3.sigma_t + lam3 * e3
        if params.composition == "position_first":
            tv2 = task_velocity(T2.J[:, :2], rhs2[:, :2], T2.activation[:, :2], G, Gi)
            J3 = np.concatenate([T2.J[:, 2:], T3.J], axis=1)
            r3 = np.concatenate([rhs2[:, 2:], rhs3], axis=1)
            tv3 = task_velocity(J3, r3, np.ones((n, 4)), G, Gi)
            return compose(tv1, tv2, tv3)
        tv2 = task_velocity(T2.J, rhs2, T2.activation, G, Gi)
        tv3: TaskVelocity = task_velocity(T3.J, rhs3, T3.activation, G, Gi)
        alpha = params.soft_alpha if params.composition == "soft" else 1.0
        return compose(tv1, tv2, tv3, alpha2=alpha)

    hi2, hi3, lo = params.tracking_gain_max, params.sync_gain_max, params.gain_min
    if params.gains == "fuzzy":
        if rulebase is None:
            raise ValueError("gains='fuzzy' needs a rulebase")
        lam2 = np.clip(rulebase.lambda2.evaluate(e2, inp.wheels), lo, hi2)
        lam3 = np.clip(rulebase.lambda3.evaluate(e3, inp.wheels), lo, hi3)
    elif params.gains == "fixed":
        lam2 = np.full((n, 3), params.fixed_gain)
        lam3 = np.full((n, 3), min(params.fixed_gain, hi3))
    else:  # oracle: largest common scale of the gain bounds keeping wheels under the margin
        a, _ = command(np.zeros((n, 3)), np.zeros((n, 3)))
        full, _ = command(np.full((n, 3), hi2), np.full((n, 3), hi3))
        s = _oracle_scale(a, full - a, params.saturation_margin * robot.wheel_max_speed)
        s = np.maximum(s, lo / max(hi2, 1e-12))
        lam2 = np.repeat((s * hi2)[:, None], 3, axis=1)
        lam3 = np.repeat((s * hi3)[:, None], 3, axis=1)
    phi_dot, contrib = command(lam2, lam3)
    raw = np.where(bad[:, None], np.nan, phi_dot[:, :2])
    wheels, saturated, invalid = saturate(raw, limit=robot.wheel_max_speed)
    with np.errstate(invalid="ignore"):
        raw_peak = np.max(np.abs(np.nan_to_num(phi_dot[:, :2], nan=np.inf)), axis=1)
    diag = Diagnostics(
        q_d=np.concatenate([s_own.pos, s_own.theta[:, None]], axis=1),
        sigma2_err=e2,
        sigma3_err=e3,
        lam2=lam2,
        lam3=lam3,
        contrib=contrib,
        task1_active=T1.activation[:, 0] > 0.0,
        saturated=saturated,
        invalid=invalid,
        raw_peak=raw_peak,
    )
    return wheels, diag
