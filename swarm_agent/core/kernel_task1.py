r"""Task 1 of the control step on components: collision avoidance, its null space, the detour.

Written over a back-end ``xp`` like :mod:`.kernel_tasks`. ``G`` is eq. (2)'s map from the
robot's velocity ``[x_dot, y_dot, theta_dot]`` to ``[v_L, v_R, 0]`` (with the paper's wheel
sign convention, ``theta_dot = (v_L - v_R) / 2l``); ``frame = (cos theta, sin theta, l)``.
"""

from __future__ import annotations

import math
from typing import Any

from .kernel_tasks import scaled_error, smoothstep, wrap
from .params import ControllerParams

#: The detour passes the closest robot on the slot's side where the slot lies more than 45
#: degrees (``sin 45``) off the line to it. Within that band the side is the one the robot
#: already moves to (its current wheel speeds: the previous command, carried by every
#: host), and the slot's side only when it stands still: with two robots about as close and
#: the slot between them, "the slot's side" of each pointed the detour to opposite sides,
#: and the robot flickered between them as the closest one changed (issue 28, seed 53).
DETOUR_BAND = 0.7071067811865476
#: The forward speed, m/s, below which a robot counts as standing still for the side.
DETOUR_MOVING = 0.05

__all__ = ["DETOUR_BAND", "DETOUR_MOVING", "G", "G_inv", "detour", "null_space1", "task1",
           "task1_activation", "to_obstacle"]


def G(v0: Any, v1: Any, v2: Any, cth: Any, sth: Any, hl: float) -> tuple[Any, Any, Any]:
    r"""Eq. (2): :math:`G [\dot x, \dot y, \dot\theta]^T`, wheel speeds and the lateral slip."""
    u = cth * v0 + sth * v1
    return u + hl * v2, u + -hl * v2, -sth * v0 + cth * v1


def G_inv(w0: Any, w1: Any, w2: Any, cth: Any, sth: Any, hl: float) -> tuple[Any, Any, Any]:
    r""":math:`G^{-1} [v_L, v_R, s]^T`, the robot velocity of wheel speeds."""
    hc, hs, gl = 0.5 * cth, 0.5 * sth, 0.5 / hl
    return (hc * w0 + hc * w1 + -sth * w2, hs * w0 + hs * w1 + cth * w2, gl * w0 + -gl * w1)


def detour(xp: Any, *, q: tuple[Any, Any, Any], to_obstacle: tuple[Any, Any, Any], present: Any,
           slot_pose: tuple[Any, ...], error: tuple[Any, ...], wheels: tuple[Any, Any], theta_d: Any,
           rot: tuple[float, float], rotation_rate: float, axis: bool,
           params: ControllerParams) -> tuple[Any, ...]:
    r"""Local-minimum escape: the point task 2 tracks, slid beside the closest robot.

    Parameters
    ----------
    to_obstacle : tuple
        :func:`to_obstacle`.
    slot_pose : tuple
        :func:`.kernel_tasks.slot` of the robot: ``(px, py, Cg, Sg, vx, vy, Cgd, Sgd)``.
    error : tuple
        :func:`.kernel_tasks.scaled_error` against the slot.
    wheels : tuple
        The robot's current wheel speeds: the side it already moves to (``DETOUR_BAND``).

    Returns
    -------
    tuple
        ``(detoured, point, error, slot_rate)``: whether any robot of the batch detours,
        the tracked point ``(px, py, vx, vy)``, its :func:`.kernel_tasks.scaled_error`,
        and the true slot's ``d/dt (A^-1 R^T e)`` at fixed pose, which task 3 keeps (the
        slot, ``error`` and a placeholder where no robot detours).

    Notes
    -----
    A departure from the paper (``params.detour_clearance > 0``;
    docs/interpretation.md): with ``u`` the unit vector to the obstacle at distance ``d_o``,
    the blend ``b = near(d_o) behind(e.u) blocked(miss)`` moves the tracked point

    .. math:: p_t = p_d + b\, (p + c\, s\, u^\perp - p_d), \quad v_t = (1 - b) v_d
    """
    x, y, _ = q
    dox, doy, dob = to_obstacle
    px, py, Cg, Sg, vx, vy, Cgd, Sgd = slot_pose
    ex, ey, lx, ly, _, _, _ = error
    cr, sr = rot
    clr = params.detour_clearance
    have_o = xp.both(present, dob > 1e-9)
    so = xp.where(have_o, dob, 1.0)
    ux, uy = dox / so, doy / so
    along = ex * ux + ey * uy
    a_behind = (along - so) / 0.3
    a_near = (params.detour_start - so) / max(params.detour_start - params.collision_activation, 1e-9)
    # the blend is positive only where both ramps start (a smoothstep of x <= 0 or NaN is 0 or
    # NaN): where no robot is near and behind its obstacle, nothing moves, exactly as below
    if not xp.any(xp.both(have_o, xp.both(a_near > 0.0, a_behind > 0.0))):
        return False, (px, py, vx, vy), error, (vx, vy)
    lateral = ux * ey - uy * ex
    gn = xp.maximum(xp.sqrt(ex * ex + ey * ey), 1e-9)
    miss = abs(lateral) / gn * so
    a_blocked = (clr - miss) / (0.5 * clr)
    behind, blocked, near = smoothstep(xp, a_behind), smoothstep(xp, a_blocked), smoothstep(xp, a_near)
    blend = xp.where(have_o, near * behind * blocked, 0.0)
    moved = xp.any(blend > 0.0)
    if not moved:
        return moved, (px, py, vx, vy), error, (vx, vy)
    rr = rotation_rate
    slot_rate = (((vx * cr + vy * sr) + rr * ly) / Cg - lx * Cgd / (Cg * Cg),
                 ((vx * -sr + vy * cr) + rr * -lx) / Sg - ly * Sgd / (Sg * Sg))
    # ``detour_moving_side``: the slot's side where it is clearly off the line; else the
    # side the robot moves to
    slot_side = xp.where(lateral > 0.05, 1.0, -1.0)  # right when straight behind
    if params.detour_moving_side:
        moving = 0.5 * (wheels[0] + wheels[1]) * (ux * xp.sin(q[2]) - uy * xp.cos(q[2]))
        side = xp.where(abs(lateral) > DETOUR_BAND * gn, xp.where(lateral > 0.0, 1.0, -1.0),
                        xp.where(moving > DETOUR_MOVING, 1.0,
                                 xp.where(moving < -DETOUR_MOVING, -1.0, slot_side)))
    else:  # aea3b5d's law: the slot's side
        side = slot_side
    tx = px + blend * ((x + clr * side * -uy) - px)
    ty = py + blend * ((y + clr * side * ux) - py)
    point = (tx, ty, vx * (1.0 - blend), vy * (1.0 - blend))
    err = scaled_error(slot_x=tx, slot_y=ty, Cg=Cg, Sg=Sg, q=q, theta_d=theta_d, rot=rot,
                       axis=axis)
    return moved, point, err, slot_rate


def to_obstacle(xp: Any, *, q: tuple[Any, Any, Any], obstacle: tuple[Any, Any],
                present: Any) -> tuple[Any, Any, Any]:
    """The vector to the closest robot (zero where none) and its length."""
    tx, ty = obstacle[0] - q[0], obstacle[1] - q[1]
    if not xp.all(present):  # no robot sensed somewhere: a zero vector there
        tx, ty = xp.where(present, tx, 0.0), xp.where(present, ty, 0.0)
    return tx, ty, xp.sqrt(tx * tx + ty * ty)


def task1_activation(xp: Any, *, to_obstacle: tuple[Any, Any, Any], present: Any,
                     lower: tuple[Any, Any], frame: tuple[Any, Any, float],
                     params: ControllerParams, margin: float) -> tuple[Any, ...]:
    r"""Activation ``h`` of task 1 from the closing speed the lower tasks would produce.

    Parameters
    ----------
    to_obstacle : tuple
        :func:`to_obstacle`.
    lower : tuple
        ``(v_L, v_R)`` of tasks 2 and 3 alone (their candidate command).
    margin : float
        ``saturation_margin * wheel_max_speed``: the headway's closing speed is that of the
        candidate scaled under it (the speed the robot can be commanded).

    Returns
    -------
    tuple
        ``(h, to_obstacle, dist, dist_safe, closing)``: the activation in [0, 1], the vector
        to the closest robot (zero where none), its length, that length with 0 replaced by 1,
        and the lower tasks' speed toward it.

    Notes
    -----
    The paper's task 1 acts everywhere, which blocks the lower tasks far from any robot
    (PAPER-NOTES, "task 1 can block everything"). Its one fix (``task1_smooth`` off):
    :math:`H_1 = I` within ``collision_activation``, 0 beyond. The departure
    ``task1_smooth`` (docs/interpretation.md) ramps it smoothly between ``d_TOL`` and

    .. math:: d_{on} = d_{act} + t_h \max(\dot d_{closing}, 0) \min(1, v_m / \max|v_{L,R}|)

    (the candidate's closing speed, scaled as the feasibility bound will scale the candidate
    under the margin ``v_m``: an unbounded candidate of 10 m/s would switch task 1 on 6 m
    away, off at the next step, and chatter; issue 28). ``headway_cap`` off: the factor
    ``min(1, ...)`` is 1 (aea3b5d's law, which the shipped rule base was identified under).
    """
    tx, ty, dist = to_obstacle
    if not xp.any(present):  # no robot sensed anywhere: task 1 is off (h = 0, as d = inf gives)
        z = 0.0 * dist
        return z, (tx, ty), dist, z + 1.0, z
    cth, sth, _ = frame
    hc, hs = 0.5 * cth, 0.5 * sth
    pdx = hc * lower[0] + hc * lower[1]
    pdy = hs * lower[0] + hs * lower[1]
    dsafe = xp.where(dist > 0.0, dist, 1.0)
    closing = (tx * pdx + ty * pdy) / dsafe
    dtol = params.collision_distance
    dact = xp.where(present, dist, math.inf)
    if params.task1_smooth:
        ahead = xp.maximum(closing, 0.0)
        if params.headway_cap:  # the candidate's closing speed scaled under the margin
            peak = xp.maximum(abs(lower[0]), abs(lower[1]))
            ahead = ahead * xp.where(peak > margin, margin / xp.where(peak > margin, peak, 1.0),
                                     1.0)
        d_on = params.collision_activation + params.collision_headway * ahead
        h = smoothstep(xp, (d_on - dact) / (d_on - dtol))
    else:  # the paper's task 1, on within collision_activation (trap 1's fix only)
        h = xp.where(dact <= params.collision_activation, 1.0, 0.0)
    return h, (tx, ty), dist, dsafe, closing


def task1(xp: Any, *, q: tuple[Any, Any, Any], obstacle: tuple[Any, Any], present: Any,
          h: Any, closing: Any, frame: tuple[Any, Any, float], margin: float,
          params: ControllerParams) -> tuple[Any, ...]:
    r"""Task 1, collision avoidance: its velocity and the data of its null space (eqs. 9-10).

    Returns
    -------
    tuple
        ``(phi_dot_1, projector)``: the wheel-space velocity of eq. (7) and
        ``(h0, h1, i00, i01, i10, i11, i12, M00, M01, M11)``, the row activations, the
        normalised rows of ``J1`` (dead rows zero) and the inverse of their Gram matrix,
        which :func:`null_space1` applies.

    Notes
    -----
    With ``d``, ``alpha`` the distance and bearing (relative to the heading) of the closest
    robot and ``s`` the logistic function:

    .. math:: \sigma_1 = \begin{bmatrix} s(k_{s1}(d - d_{TOL})) \\
              s(k_{s2}(|\alpha| - a_{TOL})) \end{bmatrix}, \quad
              \sigma_{1,d} = [1, 1]^T, \quad
              \dot\varphi_1 = G J_1^+ H_1 \Lambda_1 (\sigma_{1,d} - \sigma_1)

    ``J1`` is derived from eq. (9) (eq. 10's signs slip, docs/interpretation.md);
    ``J1^+ = J1^T (J1 J1^T)^-1`` on its live rows (eq. 4). Departures: ``bearing_gate``
    (the bearing row binds only while the lower tasks close in) and ``task1_scale``
    (``Lambda_1`` scaled down where task 1 alone would pass the margin).
    """
    x, y, th = q
    ox, oy = obstacle
    cth, sth, hl = frame
    where = xp.where
    dx, dy = ox - x, oy - y
    if not xp.all(present):  # no robot sensed somewhere: one far away there (its h is 0)
        dx, dy = where(present, dx, 1e3), where(present, dy, 1e3)
    dd2 = dx * dx + dy * dy
    if xp.any(dd2 < 1e-18):  # within a nanometre: its direction is rounding, so dead ahead
        near = dd2 < 1e-18  # (d^2 alone clamped would leave eq. 9's distance row ~d/1e-9)
        dx, dy = where(near, 1e-9 * cth, dx), where(near, 1e-9 * sth, dy)
        dd2 = where(near, 1e-18, dd2)
    dd = xp.sqrt(dd2)
    alpha1 = wrap(xp.atan2(dy, dx) - th, False)
    k1, k2 = params.sigmoid_gain_distance, params.sigmoid_gain_angle
    s1 = 1.0 / (1.0 + xp.exp(-(k1 * (dd - params.collision_distance))))
    s2 = 1.0 / (1.0 + xp.exp(-(k2 * (abs(alpha1) - params.collision_angle))))
    ds1 = k1 * s1 * (1.0 - s1)
    ds2 = k2 * s2 * (1.0 - s2) * where(alpha1 < 0.0, -1.0, 1.0)
    q00, q01 = -ds1 * dx / dd, -ds1 * dy / dd
    q10, q11, q12 = ds2 * dy / dd2, -ds2 * dx / dd2, -ds2
    h0 = h1 = h
    if params.bearing_gate:  # the bearing row binds only while the lower tasks close in
        h1 = h * smoothstep(xp, (1.0 - s2) / 0.5) * smoothstep(xp, (closing + 0.05) / 0.1)
    nq0 = xp.sqrt(q00 * q00 + q01 * q01)
    nq1 = xp.sqrt(q10 * q10 + q11 * q11 + q12 * q12)
    live0 = xp.both(nq0 > 1e-300, h0 > 0.0)
    live1 = xp.both(nq1 > 1e-300, h1 > 0.0)
    dead = not xp.all(xp.both(live0, live1))  # else both rows are live for every robot
    sq0 = where(live0, nq0, 1.0) if dead else nq0
    sq1 = where(live1, nq1, 1.0) if dead else nq1
    i00, i01 = q00 / sq0, q01 / sq0
    i10, i11, i12 = q10 / sq1, q11 / sq1, q12 / sq1
    gain1 = params.collision_gain
    y10 = h0 * (gain1 * (1.0 - s1)) / sq0
    y11 = h1 * (gain1 * (1.0 - s2)) / sq1
    if dead:  # a dead row is a zero row
        i00, i01, y10 = where(live0, i00, 0.0), where(live0, i01, 0.0), where(live0, y10, 0.0)
        i10, i11 = where(live1, i10, 0.0), where(live1, i11, 0.0)
        i12, y11 = where(live1, i12, 0.0), where(live1, y11, 0.0)
    # pinv of the two live-masked rows through their Gram matrix (a dead row's diagonal is 1)
    g00 = i00 * i00 + i01 * i01
    g11 = i10 * i10 + i11 * i11 + i12 * i12
    if dead:
        g00, g11 = where(live0, g00, 1.0), where(live1, g11, 1.0)
    g01 = i00 * i10 + i01 * i11
    gdet = g00 * g11 - g01 * g01
    gdet = where(gdet != 0.0, gdet, 1.0)
    M00, M01, M11 = g11 / gdet, -g01 / gdet, g00 / gdet
    z0 = M00 * y10 + M01 * y11
    z1 = M01 * y10 + M11 * y11
    t1 = G(z0 * i00 + z1 * i10, z0 * i01 + z1 * i11, z1 * i12, cth, sth, hl)
    if params.task1_scale:  # Lambda_1 scaled down near saturation
        peak1 = xp.maximum(abs(t1[0]), abs(t1[1]))
        sc1 = xp.minimum(1.0, margin / xp.maximum(peak1, 1e-12))
        t1 = (t1[0] * sc1, t1[1] * sc1, t1[2] * sc1)
    return t1, (h0, h1, i00, i01, i10, i11, i12, M00, M01, M11)


def null_space1(v: tuple[Any, Any, Any], projector: tuple[Any, ...],
                frame: tuple[Any, Any, float]) -> tuple[Any, Any, Any]:
    r"""``N1 v`` of eq. (8), applied to a vector (never formed as a matrix).

    .. math:: N_1 v = v - G J_1^+ H_1 J_1 G^{-1} v
    """
    h0, h1, i00, i01, i10, i11, i12, M00, M01, M11 = projector
    cth, sth, hl = frame
    g0, g1, g2 = G_inv(v[0], v[1], v[2], cth, sth, hl)
    a0 = h0 * (i00 * g0 + i01 * g1)
    a1 = h1 * (i10 * g0 + i11 * g1 + i12 * g2)
    z0 = M00 * a0 + M01 * a1
    z1 = M01 * a0 + M11 * a1
    p = G(z0 * i00 + z1 * i10, z0 * i01 + z1 * i11, z1 * i12, cth, sth, hl)
    return v[0] - p[0], v[1] - p[1], v[2] - p[2]
