r"""The task functions of the control step, on components: slots, tracking, synchronisation.

Each function is one piece of section 3 of the seed paper, written over a back-end ``xp``
(:data:`.kernel.SCALAR` floats or :data:`.kernel.VECTOR` numpy columns) as element-wise
arithmetic on the components of each vector; :mod:`.kernel` composes them. Symbols follow
the paper: ``C = sgn(cos phi) |cos phi|^m`` and ``S`` likewise (eq. 11, PAPER-NOTES "signed
powers"), ``A^-1 = diag(1/C, 1/S, 1)`` floored at ``scale_floor``, ``R = R(psi)`` the shape's
rotation given as ``rot = (cos psi, sin psi)``, ``e = p_d - p``.

Task 1 (collision avoidance) and the gains are in :mod:`.kernel_task1`; the composition
(eqs. 5-8), the feasibility bound and the saturation guard in :mod:`.kernel`.
"""

from __future__ import annotations

import math
from typing import Any

from .shapes import ShapeState

__all__ = ["own_errors", "ring_errors", "scaled_error", "slot", "slot_rates", "smoothstep",
           "sync_error", "task2", "task3", "wrap"]

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi


def wrap(angle: Any, axis: bool) -> Any:
    """Angle wrapped to ``[-pi, pi)``, or to ``[-pi/2, pi/2)`` for an axis (``heading_mode``)."""
    if axis:
        return (angle + HALF_PI) % PI - HALF_PI
    return (angle + PI) % TWO_PI - PI


def smoothstep(xp: Any, x: Any) -> Any:
    """``3 u^2 - 2 u^3`` of ``u = clip(x, 0, 1)``: the smooth activations of the departures."""
    u = xp.clip(x, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def slot_rates(*, shape: ShapeState, local: tuple[Any, Any], local_rate: tuple[Any, Any],
               rot: tuple[Any, Any]) -> tuple[Any, Any]:
    """The slot's world velocity from its shape-frame offset ``local`` and that offset's rate.

    The rate rotated into the world, plus the centre's velocity and, when the shape turns,
    the offset carried around by the rotation rate (the derivative of eq. (22)).
    """
    lx, ly = local
    lxd, lyd = local_rate
    cr, sr = rot
    cvx, cvy = shape.center_dot
    rr = shape.rotation_rate
    vx = cvx + (lxd * cr - lyd * sr)
    vy = cvy + (lxd * sr + lyd * cr)
    if rr != 0.0:
        vx = cvx + (lx * (rr * -sr) + ly * (rr * -cr)) + (lxd * cr - lyd * sr)
        vy = cvy + (lx * (rr * cr) + ly * (rr * -sr)) + (lxd * sr + lyd * cr)
    return vx, vy


def slot(xp: Any, *, shape: ShapeState, phi: Any, floor: float, rot: tuple[float, float],
         velocity: bool) -> tuple[Any, ...]:
    r"""Slot of slot angle ``phi`` on the shape, its velocity and its guarded scales.

    Parameters
    ----------
    shape : ShapeState
        Shape parameters and their rates at this instant.
    phi : float or ndarray of shape (n,)
        Slot angles.
    floor : float
        ``scale_floor``: ``|C|`` and ``|S|`` are held at this value before they are inverted.
    rot : tuple of float
        ``(cos psi, sin psi)`` of the shape's rotation.
    velocity : bool
        Whether to evaluate the rates (else they are returned as zeros).

    Returns
    -------
    tuple
        ``(px, py, Cg, Sg, vx, vy, Cgd, Sgd)``: slot position, guarded scales ``C``, ``S``,
        slot velocity and the rates of the guarded scales (zero where the floor holds).

    Notes
    -----
    Eq. (11) with the radii of eq. (22) (a star adds ``d_o cos(k phi)`` to both), rotated by
    ``psi`` about the centre ``c``:

    .. math:: p_d = c + R(\psi) [C a_e, S b_e]^T, \quad
              C = \mathrm{sgn}(\cos\phi) |\cos\phi|^m, \quad
              \dot C = C \ln|\cos\phi|\, \dot m
    """
    cr, sr = rot
    c = xp.cos(phi)
    s = xp.sin(phi)
    m = shape.m
    C = xp.copysign(abs(c) ** m, c)
    S = xp.copysign(abs(s) ** m, s)
    lobes = shape.star_lobes
    star: Any = xp.cos(lobes * phi) if lobes else 0.0
    do = shape.star_offset
    ae = shape.a + do * star
    be = shape.b + do * star
    lx = C * ae
    ly = S * be
    cx, cy = shape.center
    px = cx + (lx * cr - ly * sr)
    py = cy + (lx * sr + ly * cr)
    held_c = abs(C) < floor
    held_s = abs(S) < floor
    any_c, any_s = xp.any(held_c), xp.any(held_s)  # else the floor holds nowhere: C, S as they are
    Cg = xp.where(held_c, xp.where(C < 0.0, -floor, floor), C) if any_c else C
    Sg = xp.where(held_s, xp.where(S < 0.0, -floor, floor), S) if any_s else S
    if not velocity:  # position only; the rates are not evaluated (zeros keep one return type)
        z = 0.0 * c
        return px, py, Cg, Sg, z, z, z, z
    md = shape.m_dot
    if md != 0.0:
        Cd = C * xp.log(xp.where(c != 0.0, abs(c), 1.0)) * md
        Sd = S * xp.log(xp.where(s != 0.0, abs(s), 1.0)) * md
    else:
        Cd = Sd = 0.0 * c
    aed = shape.a_dot + shape.star_offset_dot * star
    bed = shape.b_dot + shape.star_offset_dot * star
    lxd = Cd * ae + C * aed
    lyd = Sd * be + S * bed
    vx, vy = slot_rates(shape=shape, local=(lx, ly), local_rate=(lxd, lyd), rot=rot)
    Cgd = xp.where(held_c, 0.0, Cd) if any_c else Cd
    Sgd = xp.where(held_s, 0.0, Sd) if any_s else Sd
    return px, py, Cg, Sg, vx, vy, Cgd, Sgd


def scaled_error(*, slot_x: Any, slot_y: Any, Cg: Any, Sg: Any, q: tuple[Any, Any, Any],
                 theta_d: Any, rot: tuple[float, float], axis: bool) -> tuple[Any, ...]:
    r"""Scaled configuration error ``A^-1 q_e`` of one robot (eq. 14).

    Returns
    -------
    tuple
        ``(ex, ey, lx, ly, scx, scy, dth)``: ``e = p_d - p``, ``l = R^T e``, ``l / [C, S]``
        and the wrapped orientation error ``theta_d - theta``.

    Notes
    -----
    .. math:: A^{-1} q_e = [\, (R^T e)_x / C,\ (R^T e)_y / S,\ \mathrm{wrap}(\theta_d - \theta) \,]
    """
    cr, sr = rot
    x, y, th = q
    ex = slot_x - x
    ey = slot_y - y
    lx = ex * cr + ey * sr
    ly = ex * -sr + ey * cr
    return ex, ey, lx, ly, lx / Cg, ly / Sg, wrap(theta_d - th, axis)


def own_errors(xp: Any, *, shape: ShapeState, floor: float, rot: tuple[float, float],
               axis: bool, q: Any, phi: Any) -> tuple[Any, Any]:
    """The robot's own slot (with its rates) and scaled error: :func:`ring_errors`'s first half.

    Returns
    -------
    tuple
        ``(own_slot, own_error)``: :func:`slot` and :func:`scaled_error` of the robot.
    """
    own_slot = slot(xp, shape=shape, phi=phi, floor=floor, rot=rot, velocity=True)
    own = scaled_error(slot_x=own_slot[0], slot_y=own_slot[1], Cg=own_slot[2], Sg=own_slot[3],
                       q=q, theta_d=phi + shape.rotation, rot=rot, axis=axis)
    return own_slot, own


def ring_errors(xp: Any, *, shape: ShapeState, floor: float, rot: tuple[float, float],
                axis: bool, q: Any, phi: Any, q_prev: Any, phi_prev: Any, q_next: Any,
                phi_next: Any) -> tuple[Any, ...]:
    """Own slot and the scaled errors of the robot and its two ring neighbours (eqs. 11, 14).

    Returns
    -------
    tuple
        ``(own_slot, own_error, prev_error, next_error)``: :func:`slot` of the robot (with
        its rates), :func:`scaled_error` of the robot, and ``A^-1 q_e`` (three components)
        of the previous and the next robot.

    """
    psi = shape.rotation
    own_slot, own = own_errors(xp, shape=shape, floor=floor, rot=rot, axis=axis, q=q, phi=phi)
    ps = slot(xp, shape=shape, phi=phi_prev, floor=floor, rot=rot, velocity=False)
    pe = scaled_error(slot_x=ps[0], slot_y=ps[1], Cg=ps[2], Sg=ps[3], q=q_prev,
                      theta_d=phi_prev + psi, rot=rot, axis=axis)
    ns = slot(xp, shape=shape, phi=phi_next, floor=floor, rot=rot, velocity=False)
    ne = scaled_error(slot_x=ns[0], slot_y=ns[1], Cg=ns[2], Sg=ns[3], q=q_next,
                      theta_d=phi_next + psi, rot=rot, axis=axis)
    return own_slot, own, (pe[4], pe[5], pe[6]), (ne[4], ne[5], ne[6])


def sync_error(xp: Any, *, own: tuple[Any, Any, Any], prev: tuple[Any, Any, Any],
               prev_valid: Any, nxt: tuple[Any, Any, Any], next_valid: Any,
               axis: bool) -> tuple[Any, Any, Any]:
    r"""Task 3's function, the synchronisation error with the two ring neighbours (eqs. 15, 18).

    Parameters
    ----------
    own, prev, nxt : tuple
        ``A^-1 q_e`` of the robot and of robots ``i-1`` and ``i+1``.
    prev_valid, next_valid : float or ndarray
        1.0 where the neighbour's data is fresh, else 0.0: a missing neighbour counts as the
        robot itself and adds no error.

    Notes
    -----
    .. math:: \sigma_3 = \varepsilon_i - \varepsilon_{i-1}
              = 2 A_i^{-1} q_{i,e} - A_{i-1}^{-1} q_{i-1,e} - A_{i+1}^{-1} q_{i+1,e}
    """
    pvb = prev_valid > 0.0
    nvb = next_valid > 0.0
    (p0, p1, p2), (n0, n1, n2) = prev, nxt
    if not xp.all(xp.both(pvb, nvb)):  # a neighbour missing somewhere: it counts as the robot
        p0, p1, p2 = xp.where(pvb, p0, own[0]), xp.where(pvb, p1, own[1]), xp.where(pvb, p2, own[2])
        n0, n1, n2 = xp.where(nvb, n0, own[0]), xp.where(nvb, n1, own[1]), xp.where(nvb, n2, own[2])
    return 2.0 * own[0] - p0 - n0, 2.0 * own[1] - p1 - n1, wrap(2.0 * own[2] - p2 - n2, axis)


def task2(xp: Any, *, error: tuple[Any, ...], slot_velocity: tuple[Any, Any],
          scales: tuple[Any, ...], theta: Any, rot: tuple[float, float], rotation_rate: float,
          axis: bool, deadband: float) -> tuple[Any, ...]:
    r"""Task 2, tracking of the slot: error, normalised Jacobian rows, feed-forward (eqs. 16-17).

    Parameters
    ----------
    error : tuple
        :func:`scaled_error` of the robot against the point it tracks.
    slot_velocity : tuple
        ``(vx, vy)``, the tracked point's velocity.
    scales : tuple
        ``(Cg, Sg, Cgd, Sgd)``: guarded scales and their rates.
    theta : float or ndarray
        The robot's heading.
    deadband : float
        ``heading_deadband``: the heading row fades as ``w = d^2 / (d^2 + deadband^2)``.

    Returns
    -------
    tuple
        ``(e2, J2, ff2, w)``: the error ``sigma_tilde_2 = -sigma_2`` (three components), the
        rows of ``J2`` normalised to unit length ``(a00, a01, a10, a11, b0, b1, b2)`` with
        their norms ``(m20, m21, m22)`` and ``det2`` of the 2x2 block, the feed-forward
        ``d sigma_2 / dt`` at fixed pose, and the fade ``w``.

    Notes
    -----
    .. math:: \sigma_2 = \begin{bmatrix} A^{-1} R^T e \\ \mathrm{wrap}(\angle e - \theta)
              \end{bmatrix}, \quad
              J_2 = \begin{bmatrix} -A^{-1} R^T & 0 \\ w [e_y, -e_x] / d^2 & -1 \end{bmatrix}

    ``J2`` is derived from the task function (eq. 17 has a sign slip in its last row,
    docs/interpretation.md) and is block lower triangular, so ``J2^+ = J2^-1`` is a 2x2
    inverse and one back-substitution; ``P2 = G J2^-1 J2 G^-1 = I``.
    """
    ex, ey, lx, ly, scx, scy, _ = error
    vx, vy = slot_velocity
    Cg, Sg, Cgd, Sgd = scales
    cr, sr = rot
    nsr, rr, db2 = -sr, rotation_rate, deadband**2
    r00, r01 = -cr / Cg, -sr / Cg
    r10, r11 = sr / Sg, -cr / Sg
    m20 = xp.sqrt(r00 * r00 + r01 * r01)
    m21 = xp.sqrt(r10 * r10 + r11 * r11)
    a00, a01, a10, a11 = r00 / m20, r01 / m20, r10 / m21, r11 / m21
    det2 = a00 * a11 - a01 * a10
    CC, SS = Cg * Cg, Sg * Sg
    d2 = ex * ex + ey * ey
    at_slot = d2 <= 1e-24
    raw = wrap(xp.atan2(ey, ex) - theta, axis)
    if xp.any(at_slot):  # the bearing is undefined at the slot: no heading error, no row
        safe = xp.where(at_slot, 1.0, d2)
        raw = xp.where(at_slot, 0.0, raw)
        j20 = xp.where(at_slot, 0.0, ey / safe)
        j21 = xp.where(at_slot, 0.0, -ex / safe)
    else:
        j20, j21 = ey / d2, -ex / d2
    ltx = (vx * cr + vy * sr) + rr * ly
    lty = (vx * nsr + vy * cr) + rr * -lx
    st0 = ltx / Cg - lx * Cgd / CC
    st1 = lty / Sg - ly * Sgd / SS
    st2 = -(j20 * vx + j21 * vy)
    den = d2 + db2
    live = den > 0.0
    w = d2 / den if xp.all(live) else xp.where(live, d2 / xp.where(live, den, 1.0), 0.0)
    r20, r21 = j20 * w, j21 * w
    m22 = xp.sqrt(r20 * r20 + r21 * r21 + 1.0)
    b0, b1, b2 = r20 / m22, r21 / m22, -1.0 / m22
    J2 = (a00, a01, a10, a11, b0, b1, b2, m20, m21, m22, det2)
    return (-scx, -scy, -raw), J2, (st0, st1, st2), w


def task3(xp: Any, *, sigma3: tuple[Any, Any, Any], neighbours: Any, scales: tuple[Any, Any],
          rot: tuple[float, float], slot_rate: tuple[Any, Any], rotation_rate: float,
          rows: bool = True) -> tuple[Any, ...]:
    r"""Task 3, synchronisation: error, normalised Jacobian rows and feed-forward (eqs. 18-19).

    Parameters
    ----------
    sigma3 : tuple
        :func:`sync_error`.
    neighbours : float or ndarray
        ``k``, the number of fresh neighbours (0, 1 or 2).
    scales : tuple
        ``(Cg, Sg)``.
    slot_rate : tuple
        ``d/dt (A^-1 R^T e)`` at fixed pose of the robot's own slot (first two components).
    rows : bool
        Whether to evaluate the rows and the feed-forward; false where task 3 never acts
        (``keep3 = 0``, the paper's composition): only the error is needed, the rest is zeros.

    Returns
    -------
    tuple
        ``(e3, J3, ff3, live3)``: the error ``-sigma_3``, the normalised rows
        ``(c00, c01, c10, c11)`` with norms ``(m30, m31, m32)`` and ``det3``, the
        feed-forward ``k d/dt (A^-1 q_e)``, and whether the task has rows (``k > 0``).

    Notes
    -----
    Only the robot's own term of ``sigma_3`` depends on its pose:

    .. math:: J_3 = -k\, \mathrm{diag}(A_i^{-1} R^T, 1)

    (eq. 19 has ``k = 2``, both neighbours present). The normalised rows do not depend on
    ``k``; all rows are live or all dead.
    """
    Cg, Sg = scales
    cr, sr = rot
    k = neighbours
    live3 = k > 0.0
    e3 = (-sigma3[0], -sigma3[1], -sigma3[2])
    if not rows:
        z = 0.0 * k
        return e3, (z, z, z, z, z, z, z, z), (z, z, z), live3
    ks = xp.where(live3, k, 1.0)
    t00, t01 = (-ks * cr) / Cg, (-ks * sr) / Cg
    t10, t11 = (-ks * -sr) / Sg, (-ks * cr) / Sg
    m30 = xp.sqrt(t00 * t00 + t01 * t01)
    m31 = xp.sqrt(t10 * t10 + t11 * t11)
    c00, c01, c10, c11 = t00 / m30, t01 / m30, t10 / m31, t11 / m31
    J3 = (c00, c01, c10, c11, m30, m31, ks, c00 * c11 - c01 * c10)
    ff3 = (k * slot_rate[0], k * slot_rate[1], k * rotation_rate)
    return e3, J3, ff3, live3
