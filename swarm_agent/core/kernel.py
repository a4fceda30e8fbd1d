"""The control step on components, one text for one robot and for a team.

The controller's algebra is small: 2x3 and 3x3 Jacobians with a known structure. Generic
batched linear algebra (``np.linalg.pinv``, 3x3 projector matrices) costs far more in numpy's
per-call overhead than in arithmetic, above all for the agent's single robot. The step,
eqs. (5)-(19) and the guards of ``docs/interpretation.md``, is written as element-wise
arithmetic on the components of each vector, one function per piece of the paper:

* :mod:`.kernel_tasks`: the slot (eqs. 11, 22), the scaled errors (eq. 14), task 2 (eqs.
  16-17) and task 3 (eqs. 15, 18-19);
* :mod:`.kernel_task1`: task 1 (eqs. 9-10), its activation and null space, the detour;
* this module: the gains (section 4), the lower tasks' velocities (eqs. 5-7), the
  composition (eq. 8), the feasibility bound, the realisability cuts, the saturation guard
  and :func:`kernel`, which calls them in the order of the paper's Fig. 2.

Every function takes a back-end ``xp`` and runs, unchanged, on

* :data:`SCALAR`: Python floats and :mod:`math`, for one robot (the agent);
* :data:`VECTOR`: numpy arrays of shape ``(n,)``, for a team (the in-process simulator);
* :data:`.jit.COMPILED`: the same functions compiled by numba, ``xp`` a numba type whose
  methods are compiled float helpers (``xp.where(c, a, b)`` is ``a if c else b``).

The text is written for no host in particular: every ``xp.where`` evaluates both branches
(so each is safe on its own), and ``if`` tests only settings or ``xp.any``/``xp.all``.

The closed forms (docs/data/benchmarks-history-2026-12-18.md, "Where the time went"):

* task 2 and task 3: the row-normalised Jacobians are block lower triangular
  (``[[A, 0], [r, j]]`` with ``A`` 2x2), always invertible for task 2, all rows live or all
  dead for task 3; ``J^+ = J^-1`` is a 2x2 inverse and one back-substitution. ``P2 = G J2^-1
  J2 G^-1`` is the identity, so ``N2 = (1 - alpha2) I`` exactly.
* task 1: two rows, each live or dead; ``J^+ = J^T (J J^T)^-1`` with the 2x2 Gram matrix
  (dead rows get a unit diagonal and a zero row, which gives ``pinv``'s zero column).
* ``N1 v = v - G J1^+ H1 J1 G^-1 v`` is applied to vectors, never formed as a matrix.

The generic version (batched ``pinv``, explicit projectors) is a test-only oracle,
``tests/oracle``; the tests check that both agree to rounding on random configurations.
"""

from __future__ import annotations

import math
from typing import Any

from . import xp_float
from .deadlock import approach_floor, resolve
from .fuzzy import RuleBase
from .kernel_task1 import G, detour, null_space1, task1, task1_activation, to_obstacle
from .kernel_tasks import ring_errors, smoothstep, sync_error, task2, task3
from .params import ControllerParams, RobotParams
from .records import KernelIn, KernelOut
from .shapes import ShapeState

__all__ = ["SCALAR", "VECTOR", "KernelIn", "KernelOut", "compose", "feasible_scale", "gains",
           "kernel", "kernel_ring", "lower_tasks", "realisable", "saturation_guard", "within_margin"]


#: One robot on Python floats (the agent).
SCALAR = xp_float
#: A team on numpy columns: ``VECTOR``, :mod:`.xp_numpy`, loaded at the first use of the
#: name (an agent, which runs :data:`SCALAR` only, never loads numpy).
VECTOR: Any


def __getattr__(name: str) -> Any:
    if name == "VECTOR":
        from . import xp_numpy

        return xp_numpy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def gains(xp: Any, *, e2: tuple[Any, ...], e3: tuple[Any, ...], wheels: tuple[Any, Any],
          params: ControllerParams, rulebase: RuleBase | None) -> tuple[Any, Any]:
    r"""``Lambda_2`` and ``Lambda_3`` (diagonals): TS fuzzy, fixed, or the oracle's bounds.

    Notes
    -----
    Section 4: two TS systems of 128 rules each map the task errors and the wheel speeds to
    the gains, clipped to ``[gain_min, gain_max]`` (``Lambda`` stays positive definite):

    .. math:: \lambda_{k,j} = \mathrm{clip}\Big(\frac{\sum_r w_r(\tilde\sigma_k, v_L, v_R)
              (c_r^T [\tilde\sigma_k, v_L, v_R, 1])}{\sum_r w_r}, \lambda_{min},
              \lambda_{max}\Big)

    ``"oracle"`` returns the upper bounds; :func:`kernel` then scales them under the margin.
    """
    hi2, hi3, lo = params.tracking_gain_max, params.sync_gain_max, params.gain_min
    if params.gains == "fuzzy":
        if rulebase is None:
            raise ValueError("gains='fuzzy' needs a rulebase")
        g2, g3 = xp.fuzzy(rulebase, e2, e3, wheels[0], wheels[1])
        return ((xp.clip(g2[0], lo, hi2), xp.clip(g2[1], lo, hi2), xp.clip(g2[2], lo, hi2)),
                (xp.clip(g3[0], lo, hi3), xp.clip(g3[1], lo, hi3), xp.clip(g3[2], lo, hi3)))
    if params.gains == "fixed":
        fg = params.fixed_gain
        fg3 = min(fg, hi3)
        return (fg, fg, fg), (fg3, fg3, fg3)
    return (hi2, hi2, hi2), (hi3, hi3, hi3)


def lower_tasks(xp: Any, *, lam2: tuple[Any, ...], lam3: tuple[Any, ...], t2: tuple[Any, ...],
                t3: tuple[Any, ...], keep3: float, first: bool,
                frame: tuple[Any, Any, float]) -> tuple[Any, Any]:
    r"""Velocities of tasks 2 and 3 in wheel space: ``phi_dot_2`` and ``N2 phi_dot_3`` (eqs. 5-7).

    Parameters
    ----------
    lam2, lam3 : tuple
        Gain diagonals.
    t2, t3 : tuple
        :func:`.kernel_tasks.task2` and :func:`.kernel_tasks.task3`.
    keep3 : float
        ``1 - alpha2``: ``N2 = (1 - alpha2) I`` exactly (``P2 = I``); 0 for the paper's
        composition, where task 3 never acts (PAPER-NOTES, "task 3 may never act").
    first : bool
        The ``position_first`` composition: task 2 is ``sigma_2``'s position rows alone
        (``P2 = G diag(1, 1, 0) G^-1``), task 3 ``sigma_2``'s heading row stacked on
        ``sigma_3``'s three (4 x 3, solved in least squares); ``N2 phi_dot_3`` keeps the
        heading rate of that solution only (below).

    Notes
    -----
    With normalised rows (each row of ``J`` and of the right-hand side divided by the row's
    norm; ``J^+`` unchanged):

    .. math:: \dot\varphi_k = G J_k^{-1} (\dot\sigma_{d,k} + \Lambda_k \tilde\sigma_k),
              \quad \dot\sigma_{d,k} = -\partial\sigma_k / \partial t

    ``position_first``'s task 3, rows ``[b_p, b_2]`` (task 2's heading), ``[C, 0]`` and
    ``[0, 0, -1]`` (task 3's) with right-hand sides ``y_h, y_c, y_3``: its least-squares
    heading rate, with ``v = C^{-1} y_c`` and ``g = C^{-T} b_p``, is

    .. math:: \dot\theta_3 = \frac{\gamma b_2 (y_h - b_p \cdot v) - y_3}{\gamma b_2^2 + 1},
              \quad \gamma = \frac{1}{1 + |g|^2}

    (``b_2 y_h``, the heading row's own, where task 3 has no rows).
    """
    cth, sth, hl = frame
    e2, J2, ff2, w = t2
    a00, a01, a10, a11, b0, b1, b2, m20, m21, m22, det2 = J2
    y0 = (-ff2[0] + lam2[0] * e2[0]) / m20
    y1 = (-ff2[1] + lam2[1] * e2[1]) / m21
    y2 = (w * (-ff2[2] + lam2[2] * e2[2])) / m22
    u0 = (a11 * y0 - a01 * y1) / det2
    u1 = (a00 * y1 - a10 * y0) / det2
    u2 = 0.0 if first else (y2 - b0 * u0 - b1 * u1) / b2  # position_first: position rows only
    f2 = G(u0, u1, u2, cth, sth, hl)
    if keep3 == 0.0:
        z = 0.0 * f2[0]
        return f2, (z, z, z)
    e3, J3, ff3, live3 = t3
    c00, c01, c10, c11, m30, m31, m32, det3 = J3
    z0 = (-ff3[0] + lam3[0] * e3[0]) / m30
    z1 = (-ff3[1] + lam3[1] * e3[1]) / m31
    z2 = (-ff3[2] + lam3[2] * e3[2]) / m32
    v0 = (c11 * z0 - c01 * z1) / det3
    v1 = (c00 * z1 - c10 * z0) / det3
    if first:  # N2 = G diag(0, 0, 1) G^-1: the heading rate of task 3's least squares
        g0 = (c11 * b0 - c10 * b1) / det3
        g1 = (c00 * b1 - c01 * b0) / det3
        gam = 1.0 / (1.0 + g0 * g0 + g1 * g1)
        th3 = xp.where(live3, (gam * b2 * (y2 - b0 * v0 - b1 * v1) - z2) / (gam * b2 * b2 + 1.0),
                       b2 * y2)
        return f2, G(0.0, 0.0, th3, cth, sth, hl)
    f3 = G(v0, v1, -z2, cth, sth, hl)
    return f2, (xp.where(live3, keep3 * f3[0], 0.0), xp.where(live3, keep3 * f3[1], 0.0),
                xp.where(live3, keep3 * f3[2], 0.0))


def compose(*, t1: tuple[Any, ...], f2: tuple[Any, ...], f3: tuple[Any, ...],
            projector: tuple[Any, ...], active: Any, keep3: float,
            frame: tuple[Any, Any, float]) -> tuple[Any, ...]:
    r"""The null-space composition of eq. (8): ``(phi_dot, N1 phi_dot_2, N1 N2 phi_dot_3)``.

    Notes
    -----
    .. math:: \dot\varphi = \dot\varphi_1 + N_1 (\dot\varphi_2 + N_2 \dot\varphi_3)

    ``active`` false: task 1 is off for every robot, ``N1 = I`` exactly.
    """
    if not active:
        c2, c3 = f2, f3
    else:
        c2 = null_space1(f2, projector, frame)
        c3 = f3 if keep3 == 0.0 else null_space1(f3, projector, frame)  # N1 0 = 0
    return (t1[0] + c2[0] + c3[0], t1[1] + c2[1] + c3[1], t1[2] + c2[2] + c3[2]), c2, c3


def feasible_scale(xp: Any, *, full: tuple[Any, ...], base: tuple[Any, ...], margin: float) -> Any:
    r"""Largest ``s`` in [0, 1] with ``|a + s (b - a)| <= margin`` on both wheels.

    The command is affine in a common scale ``s`` of ``Lambda_2`` and ``Lambda_3``: ``a`` is
    the command at zero gains (``base``, the feed-forward only), ``b`` at the full gains.
    """
    s: Any = 1.0
    for j in range(2):
        aj, bj = base[j], full[j] - base[j]
        up = xp.where(bj > 0.0, (margin - aj) / xp.where(bj > 0.0, bj, 1.0), math.inf)
        dn = xp.where(bj < 0.0, (-margin - aj) / xp.where(bj < 0.0, bj, 1.0), math.inf)
        s = xp.minimum(s, xp.minimum(up, dn))
    s = xp.where(s == s, s, 0.0)
    return xp.clip(s, 0.0, 1.0)


def within_margin(xp: Any, *, full: tuple[Any, ...], margin: float) -> Any:
    """Where both wheels of the command ``full`` are within ``margin`` (false for NaN).

    There the feasibility scale is 1: the command at the full gains keeps the margin, so the
    bound has nothing to take (:func:`feasible_scale` gives 1 too wherever the command at
    the gains' zero is finite).
    """
    return xp.both(abs(full[0]) <= margin, abs(full[1]) <= margin)


def realisable(xp: Any, *, phi_dot: tuple[Any, ...], q: tuple[Any, Any, Any],
               to_obstacle: tuple[Any, Any], dist: Any, dist_safe: Any, present: Any,
               h: Any, frame: tuple[Any, Any, float], params: ControllerParams,
               robot: RobotParams) -> tuple[Any, Any]:
    r"""Wheel speeds ``(v_L, v_R)`` of ``phi_dot``, with task 1's priority made realisable.

    Notes
    -----
    The unicycle cannot move sideways, so the part of ``phi_dot`` that task 1's null space
    keeps may still close in. Two departures (docs/interpretation.md), each off in the
    paper's controller: ``no_closing`` cuts the forward speed ``v`` toward the obstacle by
    ``1 - h * ahead``, and the barrier (``barrier_rate > 0``) caps the closing speed:

    .. math:: v \cos\beta \le \kappa \max(d - d_{contact}, 0)

    The reach bound (``reach_period`` ``T > 0``) caps the forward speed itself,
    ``|v| <= max(m, d - d_contact) / (2 T)`` with ``m = barrier_margin``: every other robot
    is at least ``d`` away, so in one control period no pair can close by more than
    ``d - d_contact + m`` (half each), and no footprints overlap, though only the closest
    robot is sensed (docs/interpretation.md).
    """
    cth, sth, _ = frame
    tx, ty = to_obstacle
    v = 0.5 * (phi_dot[0] + phi_dot[1])
    om = 0.5 * (phi_dot[0] - phi_dot[1])
    cos_to = (cth * tx + sth * ty) / dist_safe
    # where h = 0 (not NaN) for every robot, v (1 - 0 ahead) = v: nothing to cut
    if params.no_closing and xp.any(h != 0.0):
        ahead = smoothstep(xp, (abs(cos_to) - 0.3) / 0.6)
        v = xp.where(v * cos_to > 0.0, v * (1.0 - h * ahead), v)
    if params.barrier_rate > 0.0:  # closing-speed barrier
        contact = 2.0 * robot.radius + params.barrier_margin
        have_b = xp.both(present, dist > 0.0)
        allowed = params.barrier_rate * xp.maximum(xp.where(have_b, dist, math.inf) - contact, 0.0)
        cut = xp.both(have_b, v * cos_to > allowed)
        if xp.any(cut):  # else v stays as it is
            v = xp.where(cut, xp.where(v < 0.0, -1.0, 1.0) * allowed / xp.where(cut, abs(cos_to), 1.0), v)
    if params.reach_period > 0.0:  # one step's reach toward a robot beyond the closest
        contact = 2.0 * robot.radius + params.barrier_margin
        have_r = xp.both(present, dist > 0.0)
        bound = xp.maximum(params.barrier_margin, xp.where(have_r, dist, math.inf) - contact) / (
            2.0 * params.reach_period)
        v = xp.clip(v, -bound, bound)
    return v + om, v - om


def saturation_guard(xp: Any, *, wl: Any, wr: Any, bad: Any,
                     limit: float) -> tuple[Any, Any, Any, Any, Any]:
    r"""The last word before the wheels: finite, and within ``limit``, whatever came in.

    Returns
    -------
    tuple
        ``(wl, wr, saturated, invalid, raw_peak)``. A non-finite command or input is a stop
        flagged ``invalid``; one above the limit is scaled down, keeping its direction:

    .. math:: [v_L, v_R] \leftarrow [v_L, v_R] \min(1, v_{max} / \max(|v_L|, |v_R|))
    """
    invalid = xp.invalid(bad, wl, wr)
    w0, w1 = wl, wr
    stopped = xp.any(invalid)
    if stopped:  # else the command is finite: nothing to stop, and its peak is the raw one
        w0 = xp.where(invalid, 0.0, wl)
        w1 = xp.where(invalid, 0.0, wr)
    peak = xp.maximum(abs(w0), abs(w1))
    saturated = peak > limit
    if xp.any(saturated):  # else |v_L|, |v_R| <= limit already: the scale is 1, the clip none
        scale = xp.where(saturated, limit / xp.where(saturated, peak, 1.0), 1.0)
        w0 = xp.clip(w0 * scale, -limit, limit)
        w1 = xp.clip(w1 * scale, -limit, limit)
    raw_peak = peak
    if stopped:
        raw_peak = xp.maximum(xp.where(wl == wl, abs(wl), math.inf),
                              xp.where(wr == wr, abs(wr), math.inf))
    return w0, w1, saturated, invalid, raw_peak


def kernel(inp: KernelIn, *, xp: Any, shape: ShapeState, params: ControllerParams,
           robot: RobotParams, rulebase: RuleBase | None) -> KernelOut:
    r"""One control step: the loop of the paper's Fig. 2, eqs. (5)-(19) and section 4.

    Parameters
    ----------
    inp : KernelIn
        Sanitised inputs, floats (one robot) or columns of shape ``(n,)``.
    xp : back-end
        :data:`SCALAR` or :data:`VECTOR`.
    shape, params, robot, rulebase
        As for :func:`.controller.control_step`.

    Returns
    -------
    KernelOut
        Wheel speeds within ``robot.wheel_max_speed`` and the diagnostics.

    Notes
    -----
    Task functions (:mod:`.kernel_tasks`, :mod:`.kernel_task1`), gains, then eq. (8):

    .. math:: \dot\varphi = \dot\varphi_1 + N_1 (\dot\varphi_2 + N_2 \dot\varphi_3), \quad
              \dot\varphi_k = G J_k^+ (\dot\sigma_{d,k} + \Lambda_k \tilde\sigma_k), \quad
              N_k = I - G J_k^+ J_k G^{-1}

    Every ``params.<switch>`` branch is a departure from the paper that ``--controller
    paper`` turns off (docs/interpretation.md).
    """
    rot = (math.cos(shape.rotation), math.sin(shape.rotation))
    # Slots (eqs. 11, 22) and the scaled errors of the robot and its neighbours (eq. 14)
    ring = ring_errors(xp, shape=shape, floor=params.scale_floor, rot=rot,
                       axis=params.heading_mode == "axis", q=inp.q, phi=inp.phi,
                       q_prev=inp.q_prev, phi_prev=inp.phi_prev, q_next=inp.q_next,
                       phi_next=inp.phi_next)
    return kernel_ring(inp, ring, rot, xp=xp, shape=shape, params=params, robot=robot,
                       rulebase=rulebase)


def kernel_ring(inp: KernelIn, ring: tuple[Any, ...], rot: tuple[Any, Any], *, xp: Any,
                shape: ShapeState, params: ControllerParams, robot: RobotParams,
                rulebase: RuleBase | None) -> KernelOut:
    """:func:`kernel` from the ring's errors on: everything after :func:`ring_errors`.

    ``ring`` is what :func:`ring_errors` returns for ``inp`` and ``rot`` is ``(cos psi, sin
    psi)``. A whole team's world step (:mod:`.jit`) computes each robot's own slot and
    error once (:func:`own_errors`) and gives each robot its neighbours' from those, which
    are the same numbers :func:`ring_errors` would compute again.
    """
    q, wheels, phi, _, _, prev_valid, _, _, next_valid, obstacle, present, bad = inp
    axis = params.heading_mode == "axis"
    rr = shape.rotation_rate
    theta_d = phi + shape.rotation
    own_slot, own, prev, nxt = ring
    sigma3 = sync_error(xp, own=(own[4], own[5], own[6]), prev=prev, prev_valid=prev_valid,
                        nxt=nxt, next_valid=next_valid, axis=axis)
    px, py, Cg, Sg, vx, vy, Cgd, Sgd = own_slot
    obs = to_obstacle(xp, q=q, obstacle=obstacle, present=present)
    detoured, tracked, err, slot_rate = False, (px, py, vx, vy), own, (vx, vy)
    if params.detour_clearance > 0.0:  # local-minimum escape: task 2 may track a detour point
        detoured, tracked, err, slot_rate = detour(
            xp, q=q, to_obstacle=obs, present=present, slot_pose=own_slot, error=own, wheels=wheels,
            theta_d=theta_d, rot=rot, rotation_rate=rr, axis=axis, params=params)

    # Task 2 (eqs. 16-17) and task 3 (eqs. 18-19); task 3 keeps the true slot's feed-forward
    t2 = task2(xp, error=err, slot_velocity=(tracked[2], tracked[3]), scales=(Cg, Sg, Cgd, Sgd),
               theta=q[2], rot=rot, rotation_rate=rr, axis=axis, deadband=params.heading_deadband)
    e2, ff2 = t2[0], t2[2]
    first = params.composition == "position_first"  # task 3 acts, on sigma2's heading too
    keep3 = 1.0 if first else 1.0 - (params.soft_alpha if params.composition == "soft" else 1.0)
    t3 = task3(xp, sigma3=sigma3, neighbours=prev_valid + next_valid, scales=(Cg, Sg), rot=rot,
               slot_rate=slot_rate if detoured else (ff2[0], ff2[1]), rotation_rate=rr,
               rows=keep3 != 0.0)
    e3 = t3[0]

    # Gains (section 4) and the lower tasks' velocities (eq. 7, N2 = (1 - alpha2) I)
    frame = (xp.cos(q[2]), xp.sin(q[2]), robot.half_axle)
    lam2, lam3 = gains(xp, e2=e2, e3=e3, wheels=wheels, params=params, rulebase=rulebase)
    if params.approach_gain > 0.0:  # the gain trap far from the slot (core/deadlock.py)
        lam2 = approach_floor(xp, lam2=lam2, error=err, floor=params.approach_gain)
    bound = params.gains == "oracle" or params.gain_bound  # the feasibility bound is evaluated
    f2, f3 = lower_tasks(xp, lam2=lam2, lam3=lam3, t2=t2, t3=t3, keep3=keep3, first=first,
                         frame=frame)
    lower = (f2[0] + f3[0], f2[1] + f3[1])

    # Task 1 (eqs. 9-10), active near the closest robot
    margin = params.saturation_margin * robot.wheel_max_speed
    h, to_obs, dist, dist_safe, closing = task1_activation(
        xp, to_obstacle=obs, present=present, lower=lower, frame=frame, params=params,
        margin=margin)
    acts = h > 0.0  # task 1 acts (a NaN h does not)
    t1_on = xp.any(acts)
    if t1_on:
        t1, projector = task1(xp, q=q, obstacle=obstacle, present=present, h=h, closing=closing,
                              frame=frame, margin=margin, params=params)
    else:  # task 1 is off for every robot: phi_dot_1 = 0 and N1 = I exactly
        z = 0.0 * h
        t1, projector = (z, z, z), (z, z, z, z, z, z, z, z, z, z)

    # Composition (eq. 8), with the gains bounded under the margin where asked
    bounded: Any = False
    recompose = True  # whether eq. (8) is still to be composed for the current gains
    if bound:
        composed = compose(t1=t1, f2=f2, f3=f3, projector=projector, active=t1_on,
                           keep3=keep3, frame=frame)
        recompose = False
        # s = 1 where the command at the full gains is already within the margin; the
        # command at the gains' zero (the feed-forward alone) is composed only otherwise.
        oracle = params.gains == "oracle"
        inside: Any = False  # the oracle scales every robot's bounds
        if not oracle:
            inside = within_margin(xp, full=composed[0], margin=margin)
            bounded = xp.where(inside, False, True)
        if oracle or not xp.all(inside):
            # A team too evaluates the gains' zero on its own (n,) columns: stacked under
            # the gains as (2, n) rows, every (n,) term of the tasks would broadcast, which
            # costs about 2.6 equal-shape calls at 21 robots.
            zero = (0.0, 0.0, 0.0)  # the gains' zero: feed-forward only
            f2z, f3z = lower_tasks(xp, lam2=zero, lam3=zero, t2=t2, t3=t3, keep3=keep3,
                                   first=first, frame=frame)
            base = compose(t1=t1, f2=f2z, f3=f3z, projector=projector, active=t1_on,
                           keep3=keep3, frame=frame)[0]
            s = feasible_scale(xp, full=composed[0], base=base, margin=margin)
            if oracle:  # the largest common scale of the bounds under the margin
                s = xp.maximum(s, params.gain_min / max(params.tracking_gain_max, 1e-12))
                s2h, s3h = s * params.tracking_gain_max, s * params.sync_gain_max
                lam2, lam3 = (s2h, s2h, s2h), (s3h, s3h, s3h)
                recompose = True
            else:  # feasibility bound of the adapted gains
                s = xp.where(inside, 1.0, s)
                bounded = s < 1.0
                if xp.any(bounded):
                    lam2 = (lam2[0] * s, lam2[1] * s, lam2[2] * s)
                    lam3 = (lam3[0] * s, lam3[1] * s, lam3[2] * s)
                    recompose = True
        if recompose:
            f2, f3 = lower_tasks(xp, lam2=lam2, lam3=lam3, t2=t2, t3=t3, keep3=keep3,
                                 first=first, frame=frame)
    if recompose:
        composed = compose(t1=t1, f2=f2, f3=f3, projector=projector, active=t1_on, keep3=keep3,
                           frame=frame)
    phi_dot, c2, c3 = composed
    if params.deadlock_turn > 0.0:  # deadlock resolution: the blocked and dropped parts turn
        phi_dot = resolve(xp, phi_dot=phi_dot, to_obstacle=to_obs, dist_safe=dist_safe, h=h,
                          error=err, frame=frame, axis=axis, gain=params.deadlock_turn,
                          margin=margin, wheels=wheels, commit=params.deadlock_commit)

    # Realisability of task 1's priority, then the saturation guard
    wl, wr = realisable(xp, phi_dot=phi_dot, q=q, to_obstacle=to_obs, dist=dist,
                        dist_safe=dist_safe, present=present, h=h, frame=frame, params=params,
                        robot=robot)
    w0, w1, saturated, invalid, raw_peak = saturation_guard(xp, wl=wl, wr=wr, bad=bad,
                                                           limit=robot.wheel_max_speed)
    contrib = (xp.sqrt(t1[0] * t1[0] + t1[1] * t1[1]), xp.sqrt(c2[0] * c2[0] + c2[1] * c2[1]),
               xp.sqrt(c3[0] * c3[0] + c3[1] * c3[1]))
    return KernelOut(wl=w0, wr=w1, qd=(px, py, theta_d), e2=e2, e3=e3, lam2=lam2, lam3=lam3,
                     contrib=contrib, task1_active=acts, saturated=saturated, invalid=invalid,
                     raw_peak=raw_peak, gain_bounded=bounded)
