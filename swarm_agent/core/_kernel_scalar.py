"""GENERATED from kernel.py by ``python -m swarm_agent.core._gen_scalar``: do not edit.

The control step of :mod:`.kernel` specialised for one robot on Python floats (see
:mod:`._gen_scalar` for the rewrite rules). ``tests/test_kernel.py`` checks that this file is
up to date and that it agrees with the generic kernel.
"""

# ruff: noqa
# mypy: ignore-errors
from __future__ import annotations

import math
from typing import Any

from .fuzzy import RuleBase
from .kernel import _HALF_PI, _PI, _TWO_PI
from .params import ControllerParams, RobotParams
from .records import KernelOut
from .shapes import ShapeState

_cos = math.cos
_sin = math.sin
_sqrt = math.sqrt
_atan2 = math.atan2
_log = math.log
_copysign = math.copysign
_isfinite = math.isfinite


def _max(a: float, b: float) -> float:
    return a if a >= b else b


def _min(a: float, b: float) -> float:
    return a if a <= b else b


def _exp(x: float) -> float:
    return math.exp(x if x < 700.0 else 700.0)


def _fuzzy(rb: RuleBase, e2: Any, e3: Any, vl: float, vr: float) -> Any:
    return rb.evaluate_scalar_pair(e2, e3, vl, vr)


def _slot(sh: ShapeState, fl: float, cr: float, sr: float, phi: Any, vel: bool) -> tuple[Any, ...]:
    """Slot of eq. (11) with eq. (22): position, velocity, theta, guarded scales and rates."""
    c = _cos(phi)
    s = _sin(phi)
    m = sh.m
    C = _copysign(abs(c) ** m, c)
    S = _copysign(abs(s) ** m, s)
    lobes = sh.star_lobes
    star: Any = _cos(lobes * phi) if lobes else 0.0
    do = sh.star_offset
    ae = sh.a + do * star
    be = sh.b + do * star
    lx = C * ae
    ly = S * be
    cx, cy = sh.center
    px = cx + (lx * cr - ly * sr)
    py = cy + (lx * sr + ly * cr)
    held_c = abs(C) < fl
    held_s = abs(S) < fl
    Cg = (-fl if C < 0.0 else fl) if held_c else C
    Sg = (-fl if S < 0.0 else fl) if held_s else S
    if not vel:
        z = 0.0 * c
        return (px, py, Cg, Sg, z, z, z, z)
    md = sh.m_dot
    if md != 0.0:
        Cd = C * _log(abs(c) if c != 0.0 else 1.0) * md
        Sd = S * _log(abs(s) if s != 0.0 else 1.0) * md
    else:
        Cd = Sd = 0.0 * c
    aed = sh.a_dot + sh.star_offset_dot * star
    bed = sh.b_dot + sh.star_offset_dot * star
    lxd = Cd * ae + C * aed
    lyd = Sd * be + S * bed
    cvx, cvy = sh.center_dot
    rr = sh.rotation_rate
    vx = cvx + (lxd * cr - lyd * sr)
    vy = cvy + (lxd * sr + lyd * cr)
    if rr != 0.0:
        vx = cvx + (lx * (rr * -sr) + ly * (rr * -cr)) + (lxd * cr - lyd * sr)
        vy = cvy + (lx * (rr * cr) + ly * (rr * -sr)) + (lxd * sr + lyd * cr)
    Cgd = 0.0 if held_c else Cd
    Sgd = 0.0 if held_s else Sd
    return (px, py, Cg, Sg, vx, vy, Cgd, Sgd)


def _wrap(a: Any, axis: bool) -> Any:
    if axis:
        return (a + _HALF_PI) % _PI - _HALF_PI
    return (a + _PI) % _TWO_PI - _PI


def _clip(x: Any, lo: Any, hi: Any) -> Any:
    """``min(max(x, lo), hi)``; one statement per bound, so that the float rewrite inlines both."""
    x = x if x >= lo else lo
    return x if x <= hi else hi


def _smoothstep(x: Any) -> Any:
    x = x if x >= 0.0 else 0.0
    x = x if x <= 1.0 else 1.0
    return x * x * (3.0 - 2.0 * x)


def kernel(q: tuple[Any, Any, Any], wheels: tuple[Any, Any], phi: Any, q_prev: tuple[Any, Any, Any], phi_prev: Any, pv: Any, q_next: tuple[Any, Any, Any], phi_next: Any, nv: Any, obstacle: tuple[Any, Any], present: Any, bad: Any, sh: ShapeState, params: ControllerParams, robot: RobotParams, rulebase: RuleBase | None) -> KernelOut:
    """One control step on components; inputs already finite (see :mod:`.sanitize`).

    ``pv``, ``nv`` are 1.0 / 0.0 (neighbour fresh), ``present`` a bool (obstacle sensed; its
    coordinates are finite placeholders otherwise), ``bad`` a bool (own input was not finite).
    The composition is ``"paper"`` or ``"soft"``. The sections of the body follow the
    equations below in this order; every ``params.<switch>`` branch is a departure from the
    paper that ``--controller paper`` turns off (docs/interpretation.md).

    Notes
    -----
    Slot of robot ``i`` (eq. 11, radii of eq. 22), ``C = sgn(cos phi) |cos phi|^m``:

    .. math:: p_d = c + R(\\psi) [C a, S b]^T, \\quad \\theta_d = \\phi_i + \\psi

    Task 2, tracking (eqs. 12-17), with ``e = p_d - p`` and the guarded scaling ``A^-1``:

    .. math:: \\sigma_2 = [A^{-1} R^T e;\\ \\mathrm{wrap}(\\angle e - \\theta)], \\quad
              J_2 = \\begin{bmatrix} -A^{-1} R^T & 0 \\\\ [e_y, -e_x] / d^2 & -1 \\end{bmatrix}

    Task 3, synchronisation (eqs. 14-15, 18-19):

    .. math:: \\sigma_3 = 2 A_i^{-1} q_{i,e} - A_{i-1}^{-1} q_{i-1,e} - A_{i+1}^{-1} q_{i+1,e},
              \\quad J_3 = -2\\, \\mathrm{diag}(A_i^{-1} R^T, 1)

    Task 1, collision avoidance (eqs. 9-10), ``d``, ``alpha`` distance and bearing of the
    closest robot, ``s`` the logistic function:

    .. math:: \\sigma_1 = [s(k_{s1}(d - d_{TOL})),\\ s(k_{s2}(|\\alpha| - a_{TOL}))]

    Task velocities (eqs. 5-6) and the null-space composition (eqs. 7-8), ``G`` of eq. (2):

    .. math:: \\dot\\phi_k = G J_k^+ (\\dot\\sigma_{d,k} + \\Lambda_k \\tilde\\sigma_k),
              \\quad N_k = I - G J_k^+ J_k G^{-1},
              \\quad \\dot\\phi = \\dot\\phi_1 + N_1 (\\dot\\phi_2 + N_2 \\dot\\phi_3)

    ``Lambda_2`` and ``Lambda_3`` come from the TS systems of section 4 (or are fixed);
    the first two entries of ``phi_dot`` are ``[v_L, v_R]``, then the saturation guard.
    """
    x, y, th = q
    vl, vr = wheels
    axis = params.heading_mode == 'axis'
    fl = params.scale_floor
    rot = sh.rotation
    cr, sr = (math.cos(rot), math.sin(rot))
    rr = sh.rotation_rate
    px, py, Cg, Sg, vx, vy, Cgd, Sgd = _slot(sh, fl, cr, sr, phi, True)
    ex = px - x
    ey = py - y
    lx = ex * cr + ey * sr
    ly = ex * -sr + ey * cr
    scx = lx / Cg
    scy = ly / Sg
    own_th = _wrap(phi + rot - th, axis)

    def sync(qn: tuple[Any, Any, Any], phin: Any) -> tuple[Any, Any, Any]:
        nx, ny, nth = qn
        npx, npy, nCg, nSg, _, _, _, _ = _slot(sh, fl, cr, sr, phin, False)
        nex = npx - nx
        ney = npy - ny
        return ((nex * cr + ney * sr) / nCg, (nex * -sr + ney * cr) / nSg, _wrap(phin + rot - nth, axis))
    p0, p1, p2 = sync(q_prev, phi_prev)
    n0, n1, n2 = sync(q_next, phi_next)
    theta_d = phi + rot
    pvb = pv > 0.0
    nvb = nv > 0.0
    p0, p1, p2 = (p0 if pvb else scx, p1 if pvb else scy, p2 if pvb else own_th)
    n0, n1, n2 = (n0 if nvb else scx, n1 if nvb else scy, n2 if nvb else own_th)
    s30 = 2.0 * scx - p0 - n0
    s31 = 2.0 * scy - p1 - n1
    s32 = _wrap(2.0 * own_th - p2 - n2, axis)
    k = pv + nv
    px_slot, py_slot = (px, py)
    ox, oy = obstacle
    detoured = False
    sync0: Any = 0.0
    sync1: Any = 0.0
    if params.detour_clearance > 0.0:
        clr = params.detour_clearance
        dox = ox - x if present else 0.0
        doy = oy - y if present else 0.0
        dob = _sqrt(dox * dox + doy * doy)
        have_o = present and dob > 1e-09
        so = dob if have_o else 1.0
        ux, uy = (dox / so, doy / so)
        along = ex * ux + ey * uy
        lateral = ux * ey - uy * ex
        gn = _max(_sqrt(ex * ex + ey * ey), 1e-09)
        miss = abs(lateral) / gn * so
        behind = _smoothstep((along - so) / 0.3)
        blocked = _smoothstep((clr - miss) / (0.5 * clr))
        near = _smoothstep((params.detour_start - so) / max(params.detour_start - params.collision_activation, 1e-09))
        blend = near * behind * blocked if have_o else 0.0
        if blend > 0.0:
            detoured = True
            sync0 = (vx * cr + vy * sr + rr * ly) / Cg - lx * Cgd / (Cg * Cg)
            sync1 = (vx * -sr + vy * cr + rr * -lx) / Sg - ly * Sgd / (Sg * Sg)
            side = 1.0 if lateral > 0.05 else -1.0
            px = px + blend * (x + clr * side * -uy - px)
            py = py + blend * (y + clr * side * ux - py)
            vx, vy = (vx * (1.0 - blend), vy * (1.0 - blend))
            ex = px - x
            ey = py - y
            lx = ex * cr + ey * sr
            ly = ex * -sr + ey * cr
            scx = lx / Cg
            scy = ly / Sg
    d2 = ex * ex + ey * ey
    at_slot = d2 <= 1e-24
    safe = 1.0 if at_slot else d2
    raw = 0.0 if at_slot else _wrap(_atan2(ey, ex) - th, axis)
    j20 = 0.0 if at_slot else ey / safe
    j21 = 0.0 if at_slot else -ex / safe
    ltx = vx * cr + vy * sr + rr * ly
    lty = vx * -sr + vy * cr + rr * -lx
    st0 = ltx / Cg - lx * Cgd / (Cg * Cg)
    st1 = lty / Sg - ly * Sgd / (Sg * Sg)
    st2 = -(j20 * vx + j21 * vy)
    den = d2 + params.heading_deadband ** 2
    w = d2 / (den if den > 0.0 else 1.0) if den > 0.0 else 0.0
    e20, e21, e22 = (-scx, -scy, -raw)
    e30, e31, e32 = (-s30, -s31, -s32)
    r00, r01 = (-cr / Cg, -sr / Cg)
    r10, r11 = (sr / Sg, -cr / Sg)
    r20, r21 = (j20 * w, j21 * w)
    m20 = _sqrt(r00 * r00 + r01 * r01)
    m21 = _sqrt(r10 * r10 + r11 * r11)
    m22 = _sqrt(r20 * r20 + r21 * r21 + 1.0)
    a00, a01, a10, a11 = (r00 / m20, r01 / m20, r10 / m21, r11 / m21)
    b0, b1, b2 = (r20 / m22, r21 / m22, -1.0 / m22)
    det2 = a00 * a11 - a01 * a10
    live3 = k > 0.0
    ks = k if live3 else 1.0
    t00, t01 = (-ks * cr / Cg, -ks * sr / Cg)
    t10, t11 = (-ks * -sr / Sg, -ks * cr / Sg)
    m30 = _sqrt(t00 * t00 + t01 * t01)
    m31 = _sqrt(t10 * t10 + t11 * t11)
    m32 = ks
    c00, c01, c10, c11 = (t00 / m30, t01 / m30, t10 / m31, t11 / m31)
    det3 = c00 * c11 - c01 * c10
    if detoured:
        s3t0, s3t1 = (k * sync0, k * sync1)
    else:
        s3t0, s3t1 = (k * st0, k * st1)
    s3t2 = k * rr
    cth, sth = (_cos(th), _sin(th))
    hl = robot.half_axle
    gl = 0.5 / hl
    hc, hs = (0.5 * cth, 0.5 * sth)

    def G(q0: Any, q1: Any, q2: Any) -> tuple[Any, Any, Any]:
        u = cth * q0 + sth * q1
        return (u + hl * q2, u + -hl * q2, -sth * q0 + cth * q1)

    def Gi(v0: Any, v1: Any, v2: Any) -> tuple[Any, Any, Any]:
        return (hc * v0 + hc * v1 + -sth * v2, hs * v0 + hs * v1 + cth * v2, gl * v0 + -gl * v1)
    alpha = params.soft_alpha if params.composition == 'soft' else 1.0
    keep3 = 1.0 - alpha

    def lower(l20: Any, l21: Any, l22: Any, l30: Any, l31: Any, l32: Any) -> tuple[Any, ...]:
        """Tasks 2 and 3 in wheel space: phi_dot_2 and N2 phi_dot_3 = (1 - alpha2) phi_dot_3."""
        y0 = (-st0 + l20 * e20) / m20
        y1 = (-st1 + l21 * e21) / m21
        y2 = w * (-st2 + l22 * e22) / m22
        u0 = (a11 * y0 - a01 * y1) / det2
        u1 = (a00 * y1 - a10 * y0) / det2
        u2 = (y2 - b0 * u0 - b1 * u1) / b2
        f = G(u0, u1, u2)
        if keep3 == 0.0:
            z = 0.0 * f[0]
            return (f, (z, z, z))
        z0 = (-s3t0 + l30 * e30) / m30
        z1 = (-s3t1 + l31 * e31) / m31
        z2 = (-s3t2 + l32 * e32) / m32
        v0 = (c11 * z0 - c01 * z1) / det3
        v1 = (c00 * z1 - c10 * z0) / det3
        v2 = -z2
        g = G(v0, v1, v2)
        return (f, (keep3 * g[0] if live3 else 0.0, keep3 * g[1] if live3 else 0.0, keep3 * g[2] if live3 else 0.0))
    hi2, hi3, lo = (params.tracking_gain_max, params.sync_gain_max, params.gain_min)
    if params.gains == 'fuzzy':
        if rulebase is None:
            raise ValueError("gains='fuzzy' needs a rulebase")
        g2, g3 = _fuzzy(rulebase, (e20, e21, e22), (e30, e31, e32), vl, vr)
        lam2 = (_clip(g2[0], lo, hi2), _clip(g2[1], lo, hi2), _clip(g2[2], lo, hi2))
        lam3 = (_clip(g3[0], lo, hi3), _clip(g3[1], lo, hi3), _clip(g3[2], lo, hi3))
    elif params.gains == 'fixed':
        fg = params.fixed_gain
        lam2 = (fg, fg, fg)
        fg3 = min(fg, hi3)
        lam3 = (fg3, fg3, fg3)
    else:
        lam2, lam3 = ((hi2, hi2, hi2), (hi3, hi3, hi3))
    f2, f3 = lower(lam2[0], lam2[1], lam2[2], lam3[0], lam3[1], lam3[2])
    cand0 = f2[0] + f3[0]
    cand1 = f2[1] + f3[1]
    pdx = hc * cand0 + hc * cand1
    pdy = hs * cand0 + hs * cand1
    tx = ox - x if present else 0.0
    ty = oy - y if present else 0.0
    dist = _sqrt(tx * tx + ty * ty)
    dsafe = dist if dist > 0.0 else 1.0
    closing = (tx * pdx + ty * pdy) / dsafe
    dtol = params.collision_distance
    dact = dist if present else math.inf
    if params.task1_smooth:
        d_on = params.collision_activation + params.collision_headway * (closing if closing >= 0.0 else 0.0)
        h = _smoothstep((d_on - dact) / (d_on - dtol))
    else:
        h = 1.0 if dact <= params.collision_activation else 0.0
    margin = params.saturation_margin * robot.wheel_max_speed
    h0 = h
    t1_on = h > 0.0
    if t1_on:
        dx = ox - x if present else 1000.0
        dy = oy - y if present else 1000.0
        dd2 = _max(dx * dx + dy * dy, 1e-18)
        dd = _sqrt(dd2)
        alpha1 = _wrap(_atan2(dy, dx) - th, False)
        k1, k2 = (params.sigmoid_gain_distance, params.sigmoid_gain_angle)
        s1 = 1.0 / (1.0 + _exp(-(k1 * (dd - dtol))))
        s2 = 1.0 / (1.0 + _exp(-(k2 * (abs(alpha1) - params.collision_angle))))
        ds1 = k1 * s1 * (1.0 - s1)
        ds2 = k2 * s2 * (1.0 - s2) * (-1.0 if alpha1 < 0.0 else 1.0)
        q00, q01 = (-ds1 * dx / dd, -ds1 * dy / dd)
        q10, q11, q12 = (ds2 * dy / dd2, -ds2 * dx / dd2, -ds2)
        if params.bearing_gate:
            h1 = h * _smoothstep((1.0 - s2) / 0.5) * _smoothstep((closing + 0.05) / 0.1)
        else:
            h1 = h
        nq0 = _sqrt(q00 * q00 + q01 * q01)
        nq1 = _sqrt(q10 * q10 + q11 * q11 + q12 * q12)
        live0 = nq0 > 1e-300 and h0 > 0.0
        live1 = nq1 > 1e-300 and h1 > 0.0
        sq0 = nq0 if live0 else 1.0
        sq1 = nq1 if live1 else 1.0
        i00, i01 = (q00 / sq0 if live0 else 0.0, q01 / sq0 if live0 else 0.0)
        i10, i11, i12 = (q10 / sq1 if live1 else 0.0, q11 / sq1 if live1 else 0.0, q12 / sq1 if live1 else 0.0)
        gain1 = params.collision_gain
        y10 = h0 * (gain1 * (1.0 - s1)) / sq0 if live0 else 0.0
        y11 = h1 * (gain1 * (1.0 - s2)) / sq1 if live1 else 0.0
        g00 = i00 * i00 + i01 * i01 if live0 else 1.0
        g11 = i10 * i10 + i11 * i11 + i12 * i12 if live1 else 1.0
        g01 = i00 * i10 + i01 * i11
        gdet = g00 * g11 - g01 * g01
        gdet = gdet if gdet != 0.0 else 1.0
        M00, M01, M11 = (g11 / gdet, -g01 / gdet, g00 / gdet)
        z0 = M00 * y10 + M01 * y11
        z1 = M01 * y10 + M11 * y11
        t1 = G(z0 * i00 + z1 * i10, z0 * i01 + z1 * i11, z1 * i12)
        if params.task1_scale:
            peak1 = _max(abs(t1[0]), abs(t1[1]))
            sc1 = _min(1.0, margin / (peak1 if peak1 >= 1e-12 else 1e-12))
            t1 = (t1[0] * sc1, t1[1] * sc1, t1[2] * sc1)
    else:
        z = 0.0 * h
        t1 = (z, z, z)
        h1 = i00 = i01 = i10 = i11 = i12 = M00 = M01 = M11 = z

    def N1(v: tuple[Any, Any, Any]) -> tuple[Any, Any, Any]:
        if not t1_on:
            return v
        g0, g1, g2 = Gi(v[0], v[1], v[2])
        a0 = h0 * (i00 * g0 + i01 * g1)
        a1 = h1 * (i10 * g0 + i11 * g1 + i12 * g2)
        z0 = M00 * a0 + M01 * a1
        z1 = M01 * a0 + M11 * a1
        p = G(z0 * i00 + z1 * i10, z0 * i01 + z1 * i11, z1 * i12)
        return (v[0] - p[0], v[1] - p[1], v[2] - p[2])

    def command(fa: tuple[Any, ...], fb: tuple[Any, ...]) -> tuple[tuple[Any, ...], ...]:
        c2 = N1(fa)
        c3 = fb if keep3 == 0.0 else N1(fb)
        out = (t1[0] + c2[0] + c3[0], t1[1] + c2[1] + c3[1], t1[2] + c2[2] + c3[2])
        return (out, c2, c3)

    def feasible(full: tuple[Any, ...], a_cmd: tuple[Any, ...]) -> Any:
        """Largest s in [0, 1] with |a + s (full - a)| <= margin on both wheels."""
        s: Any = 1.0
        for j in range(2):
            aj, bj = (a_cmd[j], full[j] - a_cmd[j])
            up = (margin - aj) / (bj if bj > 0.0 else 1.0) if bj > 0.0 else math.inf
            dn = (-margin - aj) / (bj if bj < 0.0 else 1.0) if bj < 0.0 else math.inf
            s = _min(s, up if up <= dn else dn)
        s = s if s == s else 0.0
        return _clip(s, 0.0, 1.0)
    bounded: Any = False
    recompose = True
    if params.gains == 'oracle' or params.gain_bound:
        fa0, fb0 = lower(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        a_cmd, _, _ = command(fa0, fb0)
        composed = command(f2, f3)
        recompose = False
        s = feasible(composed[0], a_cmd)
        if params.gains == 'oracle':
            s = _max(s, lo / max(hi2, 1e-12))
            s2h, s3h = (s * hi2, s * hi3)
            lam2 = (s2h, s2h, s2h)
            lam3 = (s3h, s3h, s3h)
            f2, f3 = lower(s2h, s2h, s2h, s3h, s3h, s3h)
            recompose = True
        else:
            bounded = s < 1.0
            if bounded:
                lam2 = (lam2[0] * s, lam2[1] * s, lam2[2] * s)
                lam3 = (lam3[0] * s, lam3[1] * s, lam3[2] * s)
                f2, f3 = lower(lam2[0], lam2[1], lam2[2], lam3[0], lam3[1], lam3[2])
                recompose = True
    if recompose:
        composed = command(f2, f3)
    phi_dot, c2, c3 = composed
    v = 0.5 * (phi_dot[0] + phi_dot[1])
    om = 0.5 * (phi_dot[0] - phi_dot[1])
    cos_to = (cth * tx + sth * ty) / dsafe
    if params.no_closing:
        ahead = _smoothstep((abs(cos_to) - 0.3) / 0.6)
        v = v * (1.0 - h0 * ahead) if v * cos_to > 0.0 else v
    if params.barrier_rate > 0.0:
        contact = 2.0 * robot.radius + params.barrier_margin
        have_b = present and dist > 0.0
        allowed = params.barrier_rate * _max((dist if have_b else math.inf) - contact, 0.0)
        cut = have_b and v * cos_to > allowed
        v = (-1.0 if v < 0.0 else 1.0) * allowed / (abs(cos_to) if cut else 1.0) if cut else v
    o0, o1 = (v + om, v - om)
    limit = robot.wheel_max_speed
    invalid = bad or not (_isfinite(o0) and _isfinite(o1))
    w0 = 0.0 if invalid else o0
    w1 = 0.0 if invalid else o1
    peak = _max(abs(w0), abs(w1))
    saturated = peak > limit
    scale = limit / (peak if saturated else 1.0) if saturated else 1.0
    w0 = _clip(w0 * scale, -limit, limit)
    w1 = _clip(w1 * scale, -limit, limit)
    raw_peak = _max(abs(o0) if o0 == o0 else math.inf, abs(o1) if o1 == o1 else math.inf)
    contrib = (_sqrt(t1[0] * t1[0] + t1[1] * t1[1]), _sqrt(c2[0] * c2[0] + c2[1] * c2[1]), _sqrt(c3[0] * c3[0] + c3[1] * c3[1]))
    return KernelOut(w0, w1, (px_slot, py_slot, theta_d), (e20, e21, e22), (e30, e31, e32), lam2, lam3, contrib, h0 > 0.0, saturated, invalid, raw_peak, bounded)
