"""Reference implementation of the controller: generic linear algebra, kept as the oracle.

:func:`reference_control_step` is the controller as first written, with batched
``np.linalg.pinv`` and 3x3 projector matrices. :func:`swarm_agent.core.control_step` (the
fast closed-form kernel in ``kernel.py``) must agree with it to rounding; the tests check that
on random configurations (it ran ``position_first`` until 9789dce, and left the core after).
It implements the loop of the paper's Fig. 2 for a batch of robots: it
evaluates the three task functions and their Jacobians, adapts ``Lambda_2`` and
``Lambda_3`` (TS fuzzy, fixed, or the oracle that teaches the fuzzy system), composes the
task velocities with eq. (8) and passes the result through the saturation guard, as
``control_step`` does. A change of the law shows in ``tests/test_kernel.py`` as a drift
from this text: follow it here, or compare against the golden alone.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core.deadlock import BRANCH, COMMIT_TURN, ESCAPE, FAR, NEAR, SPEED_FLOOR, TIE
from swarm_agent.core.fuzzy import RuleBase
from swarm_agent.core.params import ControllerParams, RobotParams
from swarm_agent.core.records import ControlInput, Diagnostics
from swarm_agent.core.sanitize import STOP_SHAPE, sanitize_team, shape_finite
from swarm_agent.core.shapes import ShapeState, slots

from .detour import detour_slots
from .nsb import TaskVelocity, compose, task_velocity, wheel_map, wheel_map_inv
from .saturation import saturate
from .tasks import heading_fade, sigma1, sigma2, sigma3, smoothstep

__all__ = ["ControlInput", "Diagnostics", "reference_control_step"]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def sanitize(inp: ControlInput) -> tuple[ControlInput, BoolArray]:
    """A batch of inputs, cleaned, and the robots whose own input was not finite.

    Returns
    -------
    clean : ControlInput
        :func:`sanitize_team`'s columns as arrays; ``prev_valid``/``next_valid`` bool,
        ``obstacle`` rows finite or all NaN.
    bad : ndarray of shape (n,) of bool
        Own pose or slot angle not finite.
    """
    k = sanitize_team(inp)
    ob = np.where(k.present[:, None], np.column_stack(k.obstacle), np.nan)
    clean = ControlInput(q=np.column_stack(k.q), wheels=np.column_stack(k.wheels), phi=k.phi,
                         q_prev=np.column_stack(k.q_prev), phi_prev=k.phi_prev,
                         prev_valid=k.prev_valid > 0.0, q_next=np.column_stack(k.q_next),
                         phi_next=k.phi_next, next_valid=k.next_valid > 0.0, obstacle=ob)
    return clean, k.bad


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


def _realisable(phi_dot: Array) -> Array:
    """Keep the wheel part of a wheel-space velocity (the lateral entry is not realisable)."""
    out = phi_dot.copy()
    out[:, 2] = 0.0
    return out


def _no_closing(
    phi_dot: Array, inp: ControlInput, toward: Array, dist: Array, h: Array, half_axle: float
) -> Array:
    """Realisability correction of task 1's priority (docs/interpretation.md).

    Eq. (8) guarantees that lower tasks do not disturb task 1 only if the lateral entry of
    ``phi_dot`` were realised; dropping it can let them close in on the obstacle. Where task
    1 is active (``h``) and the wheel command drives toward the obstacle, the forward speed
    is scaled by ``1 - h * ahead``, where ``ahead`` goes from 0 for an obstacle more than
    about 72 degrees off the direction of travel to 1 within about 25 degrees. The turn rate
    is kept, so the bearing row can still turn the robot away.
    """
    v = 0.5 * (phi_dot[:, 0] + phi_dot[:, 1])
    w = 0.5 * (phi_dot[:, 0] - phi_dot[:, 1])
    heading = np.stack([np.cos(inp.q[:, 2]), np.sin(inp.q[:, 2])], axis=1)
    cos_to = np.einsum("nj,nj->n", heading, toward) / np.where(dist > 0.0, dist, 1.0)
    ahead = smoothstep((np.abs(cos_to) - 0.3) / 0.6)
    v = np.where(v * cos_to > 0.0, v * (1.0 - h * ahead), v)
    out = phi_dot.copy()
    out[:, 0], out[:, 1] = v + w, v - w
    return out


def _barrier(phi_dot: Array, q: Array, toward: Array, dist: Array, *, rate: float,
             contact: float) -> Array:
    """Closing-speed barrier on the closest robot (docs/interpretation.md).

    The realised speed toward the obstacle is ``v cos(angle to it)``. Where it exceeds
    ``rate * (d - contact)``, the forward speed ``v`` is cut to meet the bound and the turn
    rate is kept, so ``max |wheel|`` = ``|v| + |w|`` can only fall. With ``rate * dt < 1``
    the distance to a still obstacle never drops below ``contact``.
    """
    v = 0.5 * (phi_dot[:, 0] + phi_dot[:, 1])
    w = 0.5 * (phi_dot[:, 0] - phi_dot[:, 1])
    have = np.isfinite(dist) & (dist > 0.0)
    cos_to = (np.cos(q[:, 2]) * toward[:, 0] + np.sin(q[:, 2]) * toward[:, 1]) / np.where(
        have, dist, 1.0)
    allowed = rate * np.maximum(np.where(have, dist, np.inf) - contact, 0.0)
    closing = v * cos_to
    # Where the bound binds, closing > allowed >= 0 gives |v cos| > 0: the division is safe.
    cut = have & (closing > allowed)
    v_cut = np.sign(v) * np.where(cut, allowed, 0.0) / np.where(cut, np.abs(cos_to), 1.0)
    v = np.where(cut, v_cut, v)
    out = phi_dot.copy()
    out[:, 0], out[:, 1] = v + w, v - w
    return out


def _reach(phi_dot: Array, dist: Array, *, period: float, margin: float,
           contact: float) -> Array:
    """The forward speed within ``max(m, d - contact) / (2 T)`` (kernel.realisable)."""
    v = 0.5 * (phi_dot[:, 0] + phi_dot[:, 1])
    w = 0.5 * (phi_dot[:, 0] - phi_dot[:, 1])
    have = np.isfinite(dist) & (dist > 0.0)
    bound = np.maximum(margin, np.where(have, dist, np.inf) - contact) / (2.0 * period)
    v = np.clip(v, -bound, bound)
    out = phi_dot.copy()
    out[:, 0], out[:, 1] = v + w, v - w
    return out


def _deadlock(phi_dot: Array, q: Array, toward: Array, dist: Array, h: Array, error: Array, *,
              params: ControllerParams, half_axle: float, margin: float,
              wheels: Array) -> Array:
    """Deadlock resolution (core/deadlock.py, docs/interpretation.md), on whole vectors.

    The composed holonomic velocity ``u`` (lateral entry included) with its closing part
    turned into the obstacle's tangent, ``d' = u/|u| + b (s t - n)``, ``b = h max(u.n, 0)/|u|``;
    the robot turns toward ``d'`` at ``h K w gamma`` and gains ``b min(|u|, ESCAPE) s (t.e)``
    of forward speed, both faded in from NEAR to 2 NEAR m of the world ``error`` to the
    tracked point; the wheel peak stays within ``max(margin, peak before)``.
    """
    on = h > 0.0
    th = q[:, 2]
    e = np.stack([np.cos(th), np.sin(th)], axis=1)
    e_left = np.stack([-np.sin(th), np.cos(th)], axis=1)
    v = 0.5 * (phi_dot[:, 0] + phi_dot[:, 1])
    u = v[:, None] * e + phi_dot[:, 2:3] * e_left
    un = np.linalg.norm(u, axis=1)
    d = u / np.where(un > 1e-9, un, 1.0)[:, None]
    n = toward / np.where(dist > 0.0, dist, 1.0)[:, None]
    t = np.stack([n[:, 1], -n[:, 0]], axis=1)  # right-hand tangent
    b = np.where(on, h * np.maximum(np.einsum("ij,ij->i", d, n), 0.0), 0.0)
    side = np.where(np.einsum("ij,ij->i", u, t) > -TIE, 1.0, -1.0)
    w = d + b[:, None] * (side[:, None] * t - n)
    g = np.arctan2(np.einsum("ij,ij->i", w, e_left), np.einsum("ij,ij->i", w, e))
    if params.heading_mode == "axis":  # the branch that turns as the composed command does
        g2 = g - np.where(g > 0.0, np.pi, -np.pi)
        turn = phi_dot[:, 0] - phi_dot[:, 1]
        if params.deadlock_commit:  # the robot's current turn, where it turns
            now = wheels[:, 0] - wheels[:, 1]
            turn = np.where(np.abs(now) > COMMIT_TURN, now, turn)
        agree = g * turn >= 0.0
        keep = np.where(agree, np.abs(g) < 0.5 * np.pi + BRANCH, np.abs(g) < 0.5 * np.pi - BRANCH)
        g = np.where(keep, g, g2)
    far = smoothstep((np.linalg.norm(error, axis=1) - NEAR) / NEAR)
    turn = np.where(on, h * params.deadlock_turn * far * un**2 / (un**2 + SPEED_FLOOR**2) * g, 0.0)
    dv = np.where(on, far * b * np.minimum(un, ESCAPE) * side * np.einsum("ij,ij->i", t, e), 0.0)
    out = phi_dot.copy()
    out[:, 0] = phi_dot[:, 0] + (dv + half_axle * turn)
    out[:, 1] = phi_dot[:, 1] + (dv - half_axle * turn)
    before = np.max(np.abs(phi_dot[:, :2]), axis=1)
    after = np.max(np.abs(out[:, :2]), axis=1)
    limit = np.maximum(before, margin)
    over = after > limit
    out[:, :2] *= np.where(over, limit / np.where(over, after, 1.0), 1.0)[:, None]
    return out


def _task1_activation(
    obstacle: Array, q: Array, closing: Array, params: ControllerParams
) -> Array:
    """Activation of task 1's rows from distance and closing speed.

    ``closing`` is the speed (m/s) at which the lower-priority command alone would move the
    robot toward the obstacle. The activation distance grows with it:
    ``d_on = collision_activation + collision_headway * max(closing, 0)``; the rows are fully
    on at ``collision_distance`` and below, off beyond ``d_on``, smooth in between.
    """
    d = np.linalg.norm(obstacle - q[:, :2], axis=1)
    d = np.where(np.isfinite(d), d, np.inf)
    if not params.task1_smooth:  # the paper's task 1, on within collision_activation
        h = np.where(d <= params.collision_activation, 1.0, 0.0)
        return np.stack([h, h], axis=1)
    d_on = params.collision_activation + params.collision_headway * np.maximum(closing, 0.0)
    h = smoothstep((d_on - d) / (d_on - params.collision_distance))
    return np.stack([h, h], axis=1)


def reference_control_step(
    inp: ControlInput,
    shape: ShapeState,
    *,
    params: ControllerParams,
    robot: RobotParams,
    rulebase: RuleBase | None = None,
) -> tuple[Array, Diagnostics]:
    """The generic version of :func:`swarm_agent.core.controller.control_step`.

    Same arguments, same results (to rounding): batched ``np.linalg.pinv`` and explicit
    projectors where the kernel uses closed forms. The tests' oracle for the kernel, and the
    implementation of ``composition="position_first"``.
    """
    inp, bad = sanitize(inp)
    n = inp.q.shape[0]
    if not shape_finite(shape):
        # A non-finite shape reaches no wheel: every robot stops, flagged invalid.
        shape, bad = STOP_SHAPE, np.ones(n, bool)
    fl = params.scale_floor
    s_own = slots(shape, inp.phi, scale_floor=fl)
    s_prev = slots(shape, inp.phi_prev, scale_floor=fl)
    s_next = slots(shape, inp.phi_next, scale_floor=fl)
    T1 = sigma1(inp.q, inp.obstacle, params=params)
    s_track = s_own
    if params.detour_clearance > 0.0:  # local-minimum escape (core/detour.py)
        s_track, _ = detour_slots(inp.q, inp.obstacle, s_own, start=params.detour_start,
                                  near=params.collision_activation,
                                  clearance=params.detour_clearance, wheels=inp.wheels,
                                  moving_side=params.detour_moving_side)
    T2 = sigma2(inp.q, s_track, params=params)
    T3 = sigma3(inp.q, s_own, inp.q_prev, s_prev, inp.q_next, s_next,
                prev_valid=inp.prev_valid, next_valid=inp.next_valid,
                heading_mode=params.heading_mode)
    G = wheel_map(inp.q[:, 2], half_axle=robot.half_axle)
    Gi = wheel_map_inv(inp.q[:, 2], half_axle=robot.half_axle)
    e2, e3 = -T2.sigma, -T3.sigma
    # Heading fade near the slot: scaling the heading row of J2, its feedforward and its gain
    # by w(d) scales the solved theta_dot by w(d) (docs/interpretation.md).
    w = heading_fade(inp.q, s_track, deadband=params.heading_deadband)
    J2 = T2.J.copy()
    J2[:, 2, :2] *= w[:, None]
    row_w = np.stack([np.ones(n), np.ones(n), w], axis=1)

    def command(lam2: Array, lam3: Array, tv1: TaskVelocity) -> tuple[Array, Array]:
        rhs2 = row_w * (-T2.sigma_t + lam2 * e2)
        rhs3 = -T3.sigma_t + lam3 * e3
        if params.composition == "position_first":
            tv2 = task_velocity(J2[:, :2], rhs2[:, :2], T2.activation[:, :2], G, Gi)
            J3 = np.concatenate([J2[:, 2:], T3.J], axis=1)
            r3 = np.concatenate([rhs2[:, 2:], rhs3], axis=1)
            tv3 = task_velocity(J3, r3, np.ones((n, 4)), G, Gi)
            return compose(tv1, tv2, tv3)
        tv2 = task_velocity(J2, rhs2, T2.activation, G, Gi)
        tv3 = task_velocity(T3.J, rhs3, T3.activation, G, Gi)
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
    else:
        lam2, lam3 = np.full((n, 3), hi2), np.full((n, 3), hi3)
    if params.approach_gain > 0.0:  # the gain trap far from the slot (core/deadlock.py)
        far = smoothstep((np.linalg.norm(s_track.pos - inp.q[:, :2], axis=1) - FAR) / FAR)
        lam2 = np.maximum(lam2, (params.approach_gain * far)[:, None])

    # Task 1 acts only where it must (docs/interpretation.md): within d_TOL always, and in the
    # band up to collision_activation only while the lower tasks would close the distance.
    off = TaskVelocity(phi_dot=np.zeros((n, 3)), P=np.zeros((n, 3, 3)))
    candidate, _ = command(lam2, lam3, off)
    p_dot = np.einsum("nij,nj->ni", Gi, _realisable(candidate))[:, :2]
    toward = np.nan_to_num(inp.obstacle - inp.q[:, :2])
    dist = np.linalg.norm(toward, axis=1)
    closing = np.einsum("nj,nj->n", toward, p_dot) / np.where(dist > 0.0, dist, 1.0)
    margin = params.saturation_margin * robot.wheel_max_speed
    # the headway's closing speed: of the candidate scaled under the margin, as the bound will
    peak = np.max(np.abs(candidate[:, :2]), axis=1)
    cap = np.where(peak > margin, margin / np.where(peak > margin, peak, 1.0), 1.0)
    if not params.headway_cap:  # aea3b5d's law: the candidate's closing speed as it is
        cap = np.ones_like(peak)
    activation = _task1_activation(inp.obstacle, inp.q, closing * cap, params)
    # The bearing row binds only while the obstacle is ahead (sigma_tilde_1b large); a row
    # whose error is ~0 must not freeze the robot's rotation.
    if params.bearing_gate:
        activation[:, 1] *= smoothstep((1.0 - T1.sigma[:, 1]) / 0.5) * smoothstep((closing + 0.05) / 0.1)
    tv1 = task_velocity(T1.J, params.collision_gain * (1.0 - T1.sigma), activation, G, Gi)
    # Lambda_1 is scaled down where task 1 alone would exceed the saturation margin.
    if params.task1_scale:
        peak1 = np.max(np.abs(tv1.phi_dot[:, :2]), axis=1)
        tv1 = tv1._replace(
            phi_dot=tv1.phi_dot * np.minimum(1.0, margin / np.maximum(peak1, 1e-12))[:, None])

    if params.gains == "oracle":  # largest common scale of the gain bounds under the margin
        a, _ = command(np.zeros((n, 3)), np.zeros((n, 3)), tv1)
        full, _ = command(lam2, lam3, tv1)
        s = _oracle_scale(a, full - a, margin)
        s = np.maximum(s, lo / max(hi2, 1e-12))
        lam2 = np.repeat((s * hi2)[:, None], 3, axis=1)
        lam3 = np.repeat((s * hi3)[:, None], 3, axis=1)
    bounded = np.zeros(n, bool)
    if params.gains != "oracle" and params.gain_bound:  # feasibility bound of the gains
        a, _ = command(np.zeros((n, 3)), np.zeros((n, 3)), tv1)
        full, _ = command(lam2, lam3, tv1)
        s = _oracle_scale(a, full - a, margin)
        s = np.where(np.all(np.abs(full) <= margin, axis=1), 1.0, s)  # within it: nothing to take
        bounded = s < 1.0
        lam2, lam3 = lam2 * s[:, None], lam3 * s[:, None]
    phi_dot, contrib = command(lam2, lam3, tv1)
    if params.deadlock_turn > 0.0:
        phi_dot = _deadlock(phi_dot, inp.q, toward, dist, activation[:, 0],
                            s_track.pos - inp.q[:, :2], params=params,
                            half_axle=robot.half_axle, margin=margin, wheels=inp.wheels)
    if params.no_closing:
        phi_dot = _no_closing(phi_dot, inp, toward, dist, activation[:, 0], robot.half_axle)
    if params.barrier_rate > 0.0:
        phi_dot = _barrier(phi_dot, inp.q, toward, np.where(np.isfinite(inp.obstacle[:, 0]), dist, np.inf),
                           rate=params.barrier_rate, contact=2.0 * robot.radius + params.barrier_margin)
    if params.reach_period > 0.0:  # one step's reach toward a robot beyond the closest
        phi_dot = _reach(phi_dot, np.where(np.isfinite(inp.obstacle[:, 0]), dist, np.inf),
                         period=params.reach_period, margin=params.barrier_margin,
                         contact=2.0 * robot.radius + params.barrier_margin)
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
        task1_active=activation[:, 0] > 0.0,
        saturated=saturated,
        invalid=invalid,
        raw_peak=raw_peak,
        gain_bounded=bounded,
    )
    return wheels, diag
