"""Closed-form kernel of the controller, written once for two back-ends.

The controller's algebra is small: 2x3 and 3x3 Jacobians with a known structure. Generic
batched linear algebra (``np.linalg.pinv``, 3x3 projector matrices) costs far more in numpy's
per-call overhead than in arithmetic, above all for the agent's single robot. This module
writes the whole step, eqs. (5)-(19) and the guards of ``docs/interpretation.md``, as
element-wise arithmetic on the components of each vector, and runs that one text on

* :data:`SCALAR`: Python floats and :mod:`math`, for one robot; the agent runs the same text
  rewritten for floats (``_kernel_scalar.py``, see ``_gen_scalar.py``), and ``tests/test_jit.py``
  checks that the two agree bit for bit, and
* :data:`VECTOR`: numpy arrays of shape ``(n,)``, for a team (the in-process simulator).

The closed forms (docs/benchmarks.md, "Where the time went"):

* task 2 and task 3: the row-normalised Jacobians are block lower triangular
  (``[[A, 0], [r, j]]`` with ``A`` 2x2), always invertible for task 2, all rows live or all
  dead for task 3; ``J^+ = J^-1`` is a 2x2 inverse and one back-substitution. ``P2 = G J2^-1
  J2 G^-1`` is the identity, so ``N2 = (1 - alpha2) I`` exactly.
* task 1: two rows, each live or dead; ``J^+ = J^T (J J^T)^-1`` with the 2x2 Gram matrix
  (dead rows get a unit diagonal and a zero row, which gives ``pinv``'s zero column).
* ``N1 v = v - G J1^+ H1 J1 G^-1 v`` is applied to vectors, never formed as a matrix.

:func:`swarm_agent.core.reference.reference_control_step` keeps the generic version; the
tests check that both agree to rounding on random configurations.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .fuzzy import RuleBase
from .params import ControllerParams, RobotParams
from .records import KernelOut
from .shapes import ShapeState

__all__ = ["SCALAR", "VECTOR", "KernelOut", "kernel"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi


class _Scalar:
    """Python floats and :mod:`math`: each operation costs tens of nanoseconds."""

    batched = False

    cos = staticmethod(math.cos)
    sin = staticmethod(math.sin)
    sqrt = staticmethod(math.sqrt)
    atan2 = staticmethod(math.atan2)
    log = staticmethod(math.log)
    copysign = staticmethod(math.copysign)

    @staticmethod
    def exp(x: float) -> float:
        return math.exp(x if x < 700.0 else 700.0)

    @staticmethod
    def where(c: Any, a: Any, b: Any) -> Any:
        return a if c else b

    @staticmethod
    def maximum(a: Any, b: Any) -> Any:
        return a if a >= b else b

    @staticmethod
    def minimum(a: Any, b: Any) -> Any:
        return a if a <= b else b

    @staticmethod
    def both(a: Any, b: Any) -> Any:
        return a and b

    @staticmethod
    def any(c: Any) -> bool:
        return bool(c)

    @staticmethod
    def invalid(bad: bool, a: float, b: float) -> bool:
        return bad or not (math.isfinite(a) and math.isfinite(b))

    @staticmethod
    def fuzzy(rb: RuleBase, e2: Any, e3: Any, vl: Any, vr: Any) -> tuple[Any, Any]:
        return rb.evaluate_scalar_pair(e2, e3, vl, vr)


class _Vector:
    """numpy arrays of shape ``(n,)``: each operation costs about a microsecond for small n."""

    batched = True

    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)
    atan2 = staticmethod(np.arctan2)
    log = staticmethod(np.log)
    copysign = staticmethod(np.copysign)
    where = staticmethod(np.where)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    both = staticmethod(np.logical_and)
    any = staticmethod(np.any)

    @staticmethod
    def invalid(bad: Any, a: Any, b: Any) -> Any:
        return bad | ~(np.isfinite(a) & np.isfinite(b))

    @staticmethod
    def exp(x: Any) -> Any:
        return np.exp(np.minimum(x, 700.0))

    @staticmethod
    def fuzzy(rb: RuleBase, e2: Any, e3: Any, vl: Any, vr: Any) -> tuple[Any, Any]:
        return rb.evaluate_columns_pair(e2, e3, vl, vr)


SCALAR = _Scalar()
VECTOR = _Vector()


def _slot(xp: Any, sh: ShapeState, fl: float, cr: float, sr: float, phi: Any, vel: bool) -> tuple[Any, ...]:
    """Slot of eq. (11) with eq. (22): position, velocity, theta, guarded scales and rates."""
    c = xp.cos(phi)
    s = xp.sin(phi)
    m = sh.m
    C = xp.copysign(abs(c) ** m, c)
    S = xp.copysign(abs(s) ** m, s)
    lobes = sh.star_lobes
    star: Any = xp.cos(lobes * phi) if lobes else 0.0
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
    Cg = xp.where(held_c, xp.where(C < 0.0, -fl, fl), C)
    Sg = xp.where(held_s, xp.where(S < 0.0, -fl, fl), S)
    if not vel:  # position only; the rates are not evaluated (zeros keep one return type)
        z = 0.0 * c
        return px, py, Cg, Sg, z, z, z, z
    md = sh.m_dot
    if md != 0.0:
        Cd = C * xp.log(xp.where(c != 0.0, abs(c), 1.0)) * md
        Sd = S * xp.log(xp.where(s != 0.0, abs(s), 1.0)) * md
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
    Cgd = xp.where(held_c, 0.0, Cd)
    Sgd = xp.where(held_s, 0.0, Sd)
    return px, py, Cg, Sg, vx, vy, Cgd, Sgd


def _wrap(a: Any, axis: bool) -> Any:
    if axis:
        return (a + _HALF_PI) % _PI - _HALF_PI
    return (a + _PI) % _TWO_PI - _PI


def _clip(xp: Any, x: Any, lo: Any, hi: Any) -> Any:
    """``min(max(x, lo), hi)``; one statement per bound, so that the float rewrite inlines both."""
    x = xp.maximum(x, lo)
    return xp.minimum(x, hi)


def _smoothstep(xp: Any, x: Any) -> Any:
    x = xp.maximum(x, 0.0)
    x = xp.minimum(x, 1.0)
    return x * x * (3.0 - 2.0 * x)


def kernel(
    xp: Any,
    q: tuple[Any, Any, Any],
    wheels: tuple[Any, Any],
    phi: Any,
    q_prev: tuple[Any, Any, Any],
    phi_prev: Any,
    pv: Any,
    q_next: tuple[Any, Any, Any],
    phi_next: Any,
    nv: Any,
    obstacle: tuple[Any, Any],
    present: Any,
    bad: Any,
    sh: ShapeState,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None,
) -> KernelOut:
    r"""One control step on components; inputs already finite (see :mod:`.sanitize`).

    ``pv``, ``nv`` are 1.0 / 0.0 (neighbour fresh), ``present`` a bool (obstacle sensed; its
    coordinates are finite placeholders otherwise), ``bad`` a bool (own input was not finite).
    The composition is ``"paper"`` or ``"soft"``. The sections of the body follow the
    equations below in this order; every ``params.<switch>`` branch is a departure from the
    paper that ``--controller paper`` turns off (docs/interpretation.md).

    Notes
    -----
    Slot of robot ``i`` (eq. 11, radii of eq. 22), ``C = sgn(cos phi) |cos phi|^m``:

    .. math:: p_d = c + R(\psi) [C a, S b]^T, \quad \theta_d = \phi_i + \psi

    Task 2, tracking (eqs. 12-17), with ``e = p_d - p`` and the guarded scaling ``A^-1``:

    .. math:: \sigma_2 = [A^{-1} R^T e;\ \mathrm{wrap}(\angle e - \theta)], \quad
              J_2 = \begin{bmatrix} -A^{-1} R^T & 0 \\ [e_y, -e_x] / d^2 & -1 \end{bmatrix}

    Task 3, synchronisation (eqs. 14-15, 18-19):

    .. math:: \sigma_3 = 2 A_i^{-1} q_{i,e} - A_{i-1}^{-1} q_{i-1,e} - A_{i+1}^{-1} q_{i+1,e},
              \quad J_3 = -2\, \mathrm{diag}(A_i^{-1} R^T, 1)

    Task 1, collision avoidance (eqs. 9-10), ``d``, ``alpha`` distance and bearing of the
    closest robot, ``s`` the logistic function:

    .. math:: \sigma_1 = [s(k_{s1}(d - d_{TOL})),\ s(k_{s2}(|\alpha| - a_{TOL}))]

    Task velocities (eqs. 5-6) and the null-space composition (eqs. 7-8), ``G`` of eq. (2):

    .. math:: \dot\phi_k = G J_k^+ (\dot\sigma_{d,k} + \Lambda_k \tilde\sigma_k),
              \quad N_k = I - G J_k^+ J_k G^{-1},
              \quad \dot\phi = \dot\phi_1 + N_1 (\dot\phi_2 + N_2 \dot\phi_3)

    ``Lambda_2`` and ``Lambda_3`` come from the TS systems of section 4 (or are fixed);
    the first two entries of ``phi_dot`` are ``[v_L, v_R]``, then the saturation guard.
    """
    where, maximum, minimum, sqrt = xp.where, xp.maximum, xp.minimum, xp.sqrt
    x, y, th = q
    vl, vr = wheels
    axis = params.heading_mode == "axis"
    fl = params.scale_floor
    rot = sh.rotation
    cr, sr = math.cos(rot), math.sin(rot)
    rr = sh.rotation_rate

    # --- slots and the synchronisation terms (eqs. 11, 14) ---------------------------------
    if xp.batched:  # own, previous and next robot's slots in one pass over 3n entries
        n = phi.shape[0]
        PHI = np.concatenate([phi, phi_prev, phi_next])
        X = np.concatenate([x, q_prev[0], q_next[0]])
        Y = np.concatenate([y, q_prev[1], q_next[1]])
        TH = np.concatenate([th, q_prev[2], q_next[2]])
        PX, PY, CG, SG, VX, VY, CGD, SGD = _slot(xp, sh, fl, cr, sr, PHI, True)
        EX, EY = PX - X, PY - Y
        LX, LY = EX * cr + EY * sr, EX * -sr + EY * cr
        SCX, SCY, DTH = LX / CG, LY / SG, _wrap(PHI + rot - TH, axis)
        o, b_, c_ = slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n)
        px, py, Cg, Sg, vx, vy, Cgd, Sgd = PX[o], PY[o], CG[o], SG[o], VX[o], VY[o], CGD[o], SGD[o]
        ex, ey, lx, ly, scx, scy, own_th = EX[o], EY[o], LX[o], LY[o], SCX[o], SCY[o], DTH[o]
        p0, p1, p2 = SCX[b_], SCY[b_], DTH[b_]
        n0, n1, n2 = SCX[c_], SCY[c_], DTH[c_]
    else:
        px, py, Cg, Sg, vx, vy, Cgd, Sgd = _slot(xp, sh, fl, cr, sr, phi, True)
        ex = px - x
        ey = py - y
        lx = ex * cr + ey * sr
        ly = ex * -sr + ey * cr
        scx = lx / Cg
        scy = ly / Sg
        own_th = _wrap(phi + rot - th, axis)

        def sync(qn: tuple[Any, Any, Any], phin: Any) -> tuple[Any, Any, Any]:
            nx, ny, nth = qn
            npx, npy, nCg, nSg, _, _, _, _ = _slot(xp, sh, fl, cr, sr, phin, False)
            nex = npx - nx
            ney = npy - ny
            return ((nex * cr + ney * sr) / nCg, (nex * -sr + ney * cr) / nSg,
                    _wrap(phin + rot - nth, axis))

        p0, p1, p2 = sync(q_prev, phi_prev)
        n0, n1, n2 = sync(q_next, phi_next)
    theta_d = phi + rot
    pvb = pv > 0.0
    nvb = nv > 0.0
    p0, p1, p2 = where(pvb, p0, scx), where(pvb, p1, scy), where(pvb, p2, own_th)
    n0, n1, n2 = where(nvb, n0, scx), where(nvb, n1, scy), where(nvb, n2, own_th)
    s30 = 2.0 * scx - p0 - n0
    s31 = 2.0 * scy - p1 - n1
    s32 = _wrap(2.0 * own_th - p2 - n2, axis)
    k = pv + nv
    px_slot, py_slot = px, py  # reported; task 2 may track a detour point (core/detour.py)

    ox, oy = obstacle
    detoured = False  # whether task 2 tracks a detour point (then sigma3 keeps the slot's feed-forward)
    sync0: Any = 0.0
    sync1: Any = 0.0
    if params.detour_clearance > 0.0:
        clr = params.detour_clearance
        dox = where(present, ox - x, 0.0)
        doy = where(present, oy - y, 0.0)
        dob = sqrt(dox * dox + doy * doy)
        have_o = xp.both(present, dob > 1e-9)
        so = where(have_o, dob, 1.0)
        ux, uy = dox / so, doy / so
        along = ex * ux + ey * uy
        lateral = ux * ey - uy * ex
        gn = maximum(sqrt(ex * ex + ey * ey), 1e-9)
        miss = abs(lateral) / gn * so
        behind = _smoothstep(xp, (along - so) / 0.3)
        blocked = _smoothstep(xp, (clr - miss) / (0.5 * clr))
        near = _smoothstep(xp, (params.detour_start - so)
                           / max(params.detour_start - params.collision_activation, 1e-9))
        blend = where(have_o, near * behind * blocked, 0.0)
        if xp.any(blend > 0.0):
            # sigma3's feedforward stays that of the true slot
            detoured = True
            sync0 = ((vx * cr + vy * sr) + rr * ly) / Cg - lx * Cgd / (Cg * Cg)
            sync1 = ((vx * -sr + vy * cr) + rr * -lx) / Sg - ly * Sgd / (Sg * Sg)
            side = where(lateral > 0.05, 1.0, -1.0)
            px = px + blend * ((x + clr * side * -uy) - px)
            py = py + blend * ((y + clr * side * ux) - py)
            vx, vy = vx * (1.0 - blend), vy * (1.0 - blend)
            ex = px - x
            ey = py - y
            lx = ex * cr + ey * sr
            ly = ex * -sr + ey * cr
            scx = lx / Cg
            scy = ly / Sg

    # --- sigma2 (eq. 16) and its heading fade ----------------------------------------------
    d2 = ex * ex + ey * ey
    at_slot = d2 <= 1e-24
    safe = where(at_slot, 1.0, d2)
    raw = where(at_slot, 0.0, _wrap(xp.atan2(ey, ex) - th, axis))
    j20 = where(at_slot, 0.0, ey / safe)
    j21 = where(at_slot, 0.0, -ex / safe)
    ltx = (vx * cr + vy * sr) + rr * ly
    lty = (vx * -sr + vy * cr) + rr * -lx
    st0 = ltx / Cg - lx * Cgd / (Cg * Cg)
    st1 = lty / Sg - ly * Sgd / (Sg * Sg)
    st2 = -(j20 * vx + j21 * vy)
    den = d2 + params.heading_deadband**2
    w = where(den > 0.0, d2 / where(den > 0.0, den, 1.0), 0.0)
    e20, e21, e22 = -scx, -scy, -raw
    e30, e31, e32 = -s30, -s31, -s32

    # Normalised rows of J2: [[a00, a01, 0], [a10, a11, 0], [b0, b1, b2]] (fade applied).
    r00, r01 = -cr / Cg, -sr / Cg
    r10, r11 = sr / Sg, -cr / Sg
    r20, r21 = j20 * w, j21 * w
    m20 = sqrt(r00 * r00 + r01 * r01)
    m21 = sqrt(r10 * r10 + r11 * r11)
    m22 = sqrt(r20 * r20 + r21 * r21 + 1.0)
    a00, a01, a10, a11 = r00 / m20, r01 / m20, r10 / m21, r11 / m21
    b0, b1, b2 = r20 / m22, r21 / m22, -1.0 / m22
    det2 = a00 * a11 - a01 * a10
    # J3 = -k diag(R^T / [C, S], 1): normalised rows do not depend on k (all live iff k > 0).
    live3 = k > 0.0
    ks = where(live3, k, 1.0)
    t00, t01 = (-ks * cr) / Cg, (-ks * sr) / Cg
    t10, t11 = (-ks * -sr) / Sg, (-ks * cr) / Sg
    m30 = sqrt(t00 * t00 + t01 * t01)
    m31 = sqrt(t10 * t10 + t11 * t11)
    m32 = ks
    c00, c01, c10, c11 = t00 / m30, t01 / m30, t10 / m31, t11 / m31
    det3 = c00 * c11 - c01 * c10
    if detoured:
        s3t0, s3t1 = k * sync0, k * sync1
    else:
        s3t0, s3t1 = k * st0, k * st1
    s3t2 = k * rr

    cth, sth = xp.cos(th), xp.sin(th)
    hl = robot.half_axle
    gl = 0.5 / hl
    hc, hs = 0.5 * cth, 0.5 * sth

    def G(q0: Any, q1: Any, q2: Any) -> tuple[Any, Any, Any]:
        u = cth * q0 + sth * q1
        return u + hl * q2, u + -hl * q2, -sth * q0 + cth * q1

    def Gi(v0: Any, v1: Any, v2: Any) -> tuple[Any, Any, Any]:
        return (hc * v0 + hc * v1 + -sth * v2, hs * v0 + hs * v1 + cth * v2, gl * v0 + -gl * v1)

    alpha = params.soft_alpha if params.composition == "soft" else 1.0
    keep3 = 1.0 - alpha

    def lower(l20: Any, l21: Any, l22: Any, l30: Any, l31: Any, l32: Any) -> tuple[Any, ...]:
        """Tasks 2 and 3 in wheel space: phi_dot_2 and N2 phi_dot_3 = (1 - alpha2) phi_dot_3."""
        y0 = (-st0 + l20 * e20) / m20
        y1 = (-st1 + l21 * e21) / m21
        y2 = (w * (-st2 + l22 * e22)) / m22
        u0 = (a11 * y0 - a01 * y1) / det2
        u1 = (a00 * y1 - a10 * y0) / det2
        u2 = (y2 - b0 * u0 - b1 * u1) / b2
        f = G(u0, u1, u2)
        if keep3 == 0.0:
            z = 0.0 * f[0]
            return f, (z, z, z)
        z0 = (-s3t0 + l30 * e30) / m30
        z1 = (-s3t1 + l31 * e31) / m31
        z2 = (-s3t2 + l32 * e32) / m32
        v0 = (c11 * z0 - c01 * z1) / det3
        v1 = (c00 * z1 - c10 * z0) / det3
        v2 = -z2
        g = G(v0, v1, v2)
        return f, (where(live3, keep3 * g[0], 0.0), where(live3, keep3 * g[1], 0.0),
                   where(live3, keep3 * g[2], 0.0))

    # --- gains ------------------------------------------------------------------------------
    hi2, hi3, lo = params.tracking_gain_max, params.sync_gain_max, params.gain_min
    if params.gains == "fuzzy":
        if rulebase is None:
            raise ValueError("gains='fuzzy' needs a rulebase")
        g2, g3 = xp.fuzzy(rulebase, (e20, e21, e22), (e30, e31, e32), vl, vr)
        lam2 = (_clip(xp, g2[0], lo, hi2), _clip(xp, g2[1], lo, hi2), _clip(xp, g2[2], lo, hi2))
        lam3 = (_clip(xp, g3[0], lo, hi3), _clip(xp, g3[1], lo, hi3), _clip(xp, g3[2], lo, hi3))
    elif params.gains == "fixed":
        fg = params.fixed_gain
        lam2 = (fg, fg, fg)
        fg3 = min(fg, hi3)
        lam3 = (fg3, fg3, fg3)
    else:
        lam2, lam3 = (hi2, hi2, hi2), (hi3, hi3, hi3)

    # --- task 1's activation from the closing speed of the lower tasks -----------------------
    f2, f3 = lower(lam2[0], lam2[1], lam2[2], lam3[0], lam3[1], lam3[2])
    cand0 = f2[0] + f3[0]
    cand1 = f2[1] + f3[1]
    pdx = hc * cand0 + hc * cand1
    pdy = hs * cand0 + hs * cand1
    tx = where(present, ox - x, 0.0)
    ty = where(present, oy - y, 0.0)
    dist = sqrt(tx * tx + ty * ty)
    dsafe = where(dist > 0.0, dist, 1.0)
    closing = (tx * pdx + ty * pdy) / dsafe
    dtol = params.collision_distance
    dact = where(present, dist, math.inf)
    if params.task1_smooth:
        d_on = params.collision_activation + params.collision_headway * maximum(closing, 0.0)
        h = _smoothstep(xp, (d_on - dact) / (d_on - dtol))
    else:  # the paper's task 1, on within collision_activation (trap 1's fix only)
        h = where(dact <= params.collision_activation, 1.0, 0.0)

    margin = params.saturation_margin * robot.wheel_max_speed
    h0 = h
    t1_on = xp.any(h > 0.0)
    if t1_on:
        # --- sigma1 (eq. 9) -------------------------------------------------------------------
        dx = where(present, ox - x, 1e3)
        dy = where(present, oy - y, 1e3)
        dd2 = maximum(dx * dx + dy * dy, 1e-18)
        dd = sqrt(dd2)
        alpha1 = _wrap(xp.atan2(dy, dx) - th, False)
        k1, k2 = params.sigmoid_gain_distance, params.sigmoid_gain_angle
        s1 = 1.0 / (1.0 + xp.exp(-(k1 * (dd - dtol))))
        s2 = 1.0 / (1.0 + xp.exp(-(k2 * (abs(alpha1) - params.collision_angle))))
        ds1 = k1 * s1 * (1.0 - s1)
        ds2 = k2 * s2 * (1.0 - s2) * where(alpha1 < 0.0, -1.0, 1.0)
        q00, q01 = -ds1 * dx / dd, -ds1 * dy / dd
        q10, q11, q12 = ds2 * dy / dd2, -ds2 * dx / dd2, -ds2
        if params.bearing_gate:  # the bearing row binds only while the lower tasks close in
            h1 = h * _smoothstep(xp, (1.0 - s2) / 0.5) * _smoothstep(xp, (closing + 0.05) / 0.1)
        else:
            h1 = h
        nq0 = sqrt(q00 * q00 + q01 * q01)
        nq1 = sqrt(q10 * q10 + q11 * q11 + q12 * q12)
        live0 = xp.both(nq0 > 1e-300, h0 > 0.0)
        live1 = xp.both(nq1 > 1e-300, h1 > 0.0)
        sq0 = where(live0, nq0, 1.0)
        sq1 = where(live1, nq1, 1.0)
        i00, i01 = where(live0, q00 / sq0, 0.0), where(live0, q01 / sq0, 0.0)
        i10, i11, i12 = where(live1, q10 / sq1, 0.0), where(live1, q11 / sq1, 0.0), where(live1, q12 / sq1, 0.0)
        gain1 = params.collision_gain
        y10 = where(live0, h0 * (gain1 * (1.0 - s1)) / sq0, 0.0)
        y11 = where(live1, h1 * (gain1 * (1.0 - s2)) / sq1, 0.0)
        # pinv of the two live-masked rows through their Gram matrix.
        g00 = where(live0, i00 * i00 + i01 * i01, 1.0)
        g11 = where(live1, i10 * i10 + i11 * i11 + i12 * i12, 1.0)
        g01 = i00 * i10 + i01 * i11
        gdet = g00 * g11 - g01 * g01
        gdet = where(gdet != 0.0, gdet, 1.0)
        M00, M01, M11 = g11 / gdet, -g01 / gdet, g00 / gdet

        z0 = M00 * y10 + M01 * y11  # J1^+ y1 through the Gram matrix
        z1 = M01 * y10 + M11 * y11
        t1 = G(z0 * i00 + z1 * i10, z0 * i01 + z1 * i11, z1 * i12)
        if params.task1_scale:  # Lambda_1 scaled down near saturation
            peak1 = maximum(abs(t1[0]), abs(t1[1]))
            sc1 = minimum(1.0, margin / maximum(peak1, 1e-12))
            t1 = (t1[0] * sc1, t1[1] * sc1, t1[2] * sc1)
    else:  # task 1 is off for every robot: phi_dot_1 = 0 and N1 = I exactly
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
        return v[0] - p[0], v[1] - p[1], v[2] - p[2]

    def command(fa: tuple[Any, ...], fb: tuple[Any, ...]) -> tuple[tuple[Any, ...], ...]:
        c2 = N1(fa)
        c3 = fb if keep3 == 0.0 else N1(fb)  # N1 0 = 0
        out = (t1[0] + c2[0] + c3[0], t1[1] + c2[1] + c3[1], t1[2] + c2[2] + c3[2])
        return out, c2, c3

    def feasible(full: tuple[Any, ...], a_cmd: tuple[Any, ...]) -> Any:
        """Largest s in [0, 1] with |a + s (full - a)| <= margin on both wheels."""
        s: Any = 1.0
        for j in range(2):
            aj, bj = a_cmd[j], full[j] - a_cmd[j]
            up = where(bj > 0.0, (margin - aj) / where(bj > 0.0, bj, 1.0), math.inf)
            dn = where(bj < 0.0, (-margin - aj) / where(bj < 0.0, bj, 1.0), math.inf)
            s = minimum(s, minimum(up, dn))
        s = where(s == s, s, 0.0)
        return _clip(xp, s, 0.0, 1.0)

    bounded: Any = False
    recompose = True  # whether command(f2, f3) is still to be composed for the current gains
    if params.gains == "oracle" or params.gain_bound:
        fa0, fb0 = lower(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the gains' zero: feed-forward only
        a_cmd, _, _ = command(fa0, fb0)
        composed = command(f2, f3)
        recompose = False
        s = feasible(composed[0], a_cmd)
        if params.gains == "oracle":  # largest common scale of the gain bounds under the margin
            s = maximum(s, lo / max(hi2, 1e-12))
            s2h, s3h = s * hi2, s * hi3
            lam2 = (s2h, s2h, s2h)
            lam3 = (s3h, s3h, s3h)
            f2, f3 = lower(s2h, s2h, s2h, s3h, s3h, s3h)
            recompose = True
        else:  # feasibility bound of the adapted gains
            bounded = s < 1.0
            if xp.any(bounded):
                lam2 = (lam2[0] * s, lam2[1] * s, lam2[2] * s)
                lam3 = (lam3[0] * s, lam3[1] * s, lam3[2] * s)
                f2, f3 = lower(lam2[0], lam2[1], lam2[2], lam3[0], lam3[1], lam3[2])
                recompose = True
    # the candidate's task 2 and 3 terms are reused
    if recompose:
        composed = command(f2, f3)
    phi_dot, c2, c3 = composed

    # --- realisability of task 1's priority (no closing in on the obstacle) -------------------
    v = 0.5 * (phi_dot[0] + phi_dot[1])
    om = 0.5 * (phi_dot[0] - phi_dot[1])
    cos_to = (cth * tx + sth * ty) / dsafe
    if params.no_closing:
        ahead = _smoothstep(xp, (abs(cos_to) - 0.3) / 0.6)
        v = where(v * cos_to > 0.0, v * (1.0 - h0 * ahead), v)
    if params.barrier_rate > 0.0:  # closing-speed barrier (docs/interpretation.md)
        contact = 2.0 * robot.radius + params.barrier_margin
        have_b = xp.both(present, dist > 0.0)
        allowed = params.barrier_rate * maximum(where(have_b, dist, math.inf) - contact, 0.0)
        cut = xp.both(have_b, v * cos_to > allowed)
        v = where(cut, where(v < 0.0, -1.0, 1.0) * allowed / where(cut, abs(cos_to), 1.0), v)
    o0, o1 = v + om, v - om

    # --- saturation guard --------------------------------------------------------------------
    limit = robot.wheel_max_speed
    invalid = xp.invalid(bad, o0, o1)
    w0 = where(invalid, 0.0, o0)
    w1 = where(invalid, 0.0, o1)
    peak = maximum(abs(w0), abs(w1))
    saturated = peak > limit
    scale = where(saturated, limit / where(saturated, peak, 1.0), 1.0)
    w0 = _clip(xp, w0 * scale, -limit, limit)
    w1 = _clip(xp, w1 * scale, -limit, limit)
    raw_peak = maximum(where(o0 == o0, abs(o0), math.inf), where(o1 == o1, abs(o1), math.inf))
    contrib = (sqrt(t1[0] * t1[0] + t1[1] * t1[1]), sqrt(c2[0] * c2[0] + c2[1] * c2[1]),
               sqrt(c3[0] * c3[0] + c3[1] * c3[1]))
    # positional, in the order of KernelOut's fields (keywords cost a microsecond per step)
    return KernelOut(w0, w1, (px_slot, py_slot, theta_d), (e20, e21, e22), (e30, e31, e32),
                     lam2, lam3, contrib, h0 > 0.0, saturated, invalid, raw_peak, bounded)
