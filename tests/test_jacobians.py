"""Analytic Jacobians and feedforward terms of sigma1-3 against central finite differences.

Each test draws a few hundred seeded configurations and skips, with a stated margin, those
near the documented singularities: the wrap discontinuities of the angle components, the
kink of sigma1's ``|alpha|`` at alpha = 0 (and at alpha = +-pi), and d -> 0.
"""

import dataclasses

import numpy as np
import pytest
from oracle.tasks import heading_fade, sigma1, sigma2, sigma3, wrap_half

from swarm_agent.core import ControllerParams, get_scenario, shape_state
from swarm_agent.core import slots as make_slots
from swarm_agent.core.kinematics import wrap_angle

FLOOR = ControllerParams().scale_floor
N_SHAPES = 8
N_PER_SHAPE = 50  # 400 configurations per test before skipping
H_Q = 1e-6  # step of the finite differences in q (m, rad)
H_T = 1e-5  # step of the finite differences in t (s)
# An angle component is skipped within WRAP_MARGIN rad of its wrap (or of sigma1's kinks).
# The perturbation moves the angle by at most H_Q * (1 + 1/d) <= 1.1e-5 rad for d >= 0.1 m,
# so 1e-3 rad is a factor ~100 of safety.
WRAP_MARGIN = 1e-3
MIN_DISTANCE = 0.1  # m; configurations are drawn with d >= 0.1 from the slot / obstacle
# Tolerance of J against the central difference: truncation h^2/6 |f'''| is at most
# ~1e-12 * (1/d^4 ~ 1e4) / 6 ~ 2e-9 for d >= 0.1 m (and ~1e-9 for the sigmoids with
# k <= 12 1/m); rounding is eps |f| / h ~ 2e-16 * 200 / 1e-6 ~ 4e-8 for the largest scaled
# error (|e| / scale_floor ~ 10 / 0.05). Observed maxima are ~4e-8; we allow 1e-6.
ATOL_J = 1e-6


def _schedules():
    """S2, S3, S4 on a drifting, turning frame, so that every term of sigma_t acts."""
    out = []
    for name in ("S2", "S3", "S4"):
        sched = get_scenario(name).schedule
        out.append(dataclasses.replace(sched, center_x=0.5, center_y=-1.0, center_vx=0.3,
                                       center_vy=-0.2, rotation=0.4, rotation_rate=0.07))
    return out


def _offsets(rng, n, lo, hi):
    r = rng.uniform(lo, hi, n)
    ang = rng.uniform(-np.pi, np.pi, n)
    return r[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])


def _cases(seed):
    """Yield (rng, t, schedule, phi, slot set, q): batches of random configurations."""
    rng = np.random.default_rng(seed)
    schedules = _schedules()
    for k in range(N_SHAPES):
        sched = schedules[k % len(schedules)]
        t = float(rng.uniform(0.5, 250.0))
        phi = rng.uniform(0.0, 2.0 * np.pi, N_PER_SHAPE)
        slot = make_slots(shape_state(sched, t), phi, scale_floor=FLOOR)
        q = np.column_stack([slot.pos + _offsets(rng, N_PER_SHAPE, MIN_DISTANCE, 3.0),
                             rng.uniform(-np.pi, np.pi, N_PER_SHAPE)])
        yield rng, t, sched, phi, slot, q


def _fd_jacobian(f, q):
    """Central differences of ``f(q) -> (n, k)`` w.r.t. each column of q."""
    cols = []
    for j in range(3):
        qp, qm = q.copy(), q.copy()
        qp[:, j] += H_Q
        qm[:, j] -= H_Q
        cols.append((f(qp) - f(qm)) / (2.0 * H_Q))
    return np.stack(cols, axis=2)


def _slots_at(sched, t, phi):
    return make_slots(shape_state(sched, t), phi, scale_floor=FLOOR)


def _guard_margin(slot_sets):
    """Rows whose scaling is within 1e-3 of the guard's threshold at any of the times."""
    near = np.zeros(slot_sets[0].scale.shape[0], bool)
    for s in slot_sets:
        near |= np.any(np.abs(np.abs(s.scale) - FLOOR) < 1e-3, axis=1)
    return near


@pytest.mark.parametrize("collision_angle", [np.pi / 4, 0.3, 2.5])
def test_sigma1_jacobian(collision_angle):
    params = ControllerParams(collision_angle=collision_angle)
    checked = 0
    for rng, _, _, _, _, q in _cases(301):
        obstacle = q[:, :2] + _offsets(rng, q.shape[0], MIN_DISTANCE, 1.5)
        task = sigma1(q, obstacle, params=params)
        delta = obstacle - q[:, :2]
        alpha = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - q[:, 2])
        # |alpha| has kinks at 0 and at +-pi (where the wrap flips the sign of alpha).
        keep = (np.abs(alpha) > WRAP_MARGIN) & (np.abs(alpha) < np.pi - WRAP_MARGIN)
        fd = _fd_jacobian(lambda qq, ob=obstacle: sigma1(qq, ob, params=params).sigma, q)
        np.testing.assert_allclose(task.J[keep], fd[keep], rtol=0, atol=ATOL_J)
        np.testing.assert_array_equal(task.sigma_t, 0.0)
        checked += int(keep.sum())
    assert checked >= 200


@pytest.mark.parametrize("heading_mode", ["bearing", "axis"])
@pytest.mark.parametrize("heading_deadband", [0.0, 0.05, 0.5])
def test_sigma2_jacobian_and_feedforward(heading_mode, heading_deadband):
    # sigma2 itself is the paper's task; the deadband's fade w(d) is applied by the
    # controller to J2's heading row (heading_fade). The deadband is varied here so that the
    # check still covers sigma2 if the fade moves back into the task.
    params = ControllerParams(heading_mode=heading_mode, heading_deadband=heading_deadband)
    wrap = wrap_half if heading_mode == "axis" else wrap_angle
    edge = np.pi / 2 if heading_mode == "axis" else np.pi
    checked_q = checked_t = 0
    for _, t, sched, phi, slot, q in _cases(302):
        task = sigma2(q, slot, params=params)
        e = slot.pos - q[:, :2]
        raw = wrap(np.arctan2(e[:, 1], e[:, 0]) - q[:, 2])
        keep = np.abs(raw) < edge - WRAP_MARGIN  # the wrap is at -edge = +edge
        fd = _fd_jacobian(lambda qq, s=slot: sigma2(qq, s, params=params).sigma, q)
        np.testing.assert_allclose(task.J[keep], fd[keep], rtol=0, atol=ATOL_J)
        checked_q += int(keep.sum())

        # sigma_t: the slot moves, q is fixed. The slot moves by |v| H_T <= 1e-4 m, so the
        # same wrap margin applies; rows near the guard's threshold are skipped as well.
        plus, minus = _slots_at(sched, t + H_T, phi), _slots_at(sched, t - H_T, phi)
        keep_t = keep & ~_guard_margin([slot, plus, minus])
        fd_t = (sigma2(q, plus, params=params).sigma
                - sigma2(q, minus, params=params).sigma) / (2.0 * H_T)
        # Tolerance: truncation H_T^2/6 |sigma'''| < 1e-10; rounding eps |sigma| / H_T
        # ~ 2e-16 * 200 / 1e-5 = 4e-9. Observed maxima are ~2e-8; we allow 1e-6.
        np.testing.assert_allclose(task.sigma_t[keep_t], fd_t[keep_t], rtol=0, atol=1e-6)
        checked_t += int(keep_t.sum())
    assert checked_q >= 200
    assert checked_t >= 200


def test_sigma2_paper_heading_row_is_the_bearing_error():
    # The third row is eq. (16) as written: wrap(beta - theta), with the gradient
    # [e_y, -e_x, -d^2] / d^2 (eq. 17 has the opposite sign on its second entry).
    _, _, _, _, slot, q = next(_cases(303))
    task = sigma2(q, slot, params=ControllerParams(heading_mode="bearing", heading_deadband=0.0))
    e = slot.pos - q[:, :2]
    d2 = np.sum(e**2, axis=1)
    np.testing.assert_allclose(task.sigma[:, 2],
                               wrap_angle(np.arctan2(e[:, 1], e[:, 0]) - q[:, 2]), atol=1e-15)
    np.testing.assert_allclose(task.J[:, 2, 0], e[:, 1] / d2, rtol=1e-14)
    np.testing.assert_allclose(task.J[:, 2, 1], -e[:, 0] / d2, rtol=1e-14)
    np.testing.assert_array_equal(task.J[:, 2, 2], -1.0)


def test_sigma2_at_the_slot_is_regular():
    # At d = 0 the bearing is undefined: the heading error is set to 0, J's row to [0, 0, -1].
    _, _, _, _, slot, _ = next(_cases(306))
    q = np.column_stack([slot.pos, np.linspace(-3.0, 3.0, slot.pos.shape[0])])
    for mode in ("bearing", "axis"):
        task = sigma2(q, slot, params=ControllerParams(heading_mode=mode))
        np.testing.assert_array_equal(task.sigma, 0.0)
        np.testing.assert_array_equal(task.J[:, 2], np.tile([0.0, 0.0, -1.0], (q.shape[0], 1)))
        assert np.all(np.isfinite(task.sigma_t))


def test_heading_fade():
    _, _, _, _, slot, q = next(_cases(307))
    d2 = np.sum((slot.pos - q[:, :2]) ** 2, axis=1)
    for deadband in (0.05, 0.5):
        w = heading_fade(q, slot, deadband=deadband)
        np.testing.assert_allclose(w, d2 / (d2 + deadband**2), rtol=1e-15)
    np.testing.assert_array_equal(heading_fade(q, slot, deadband=0.0), 1.0)
    on_slot = np.column_stack([slot.pos, q[:, 2]])
    for deadband in (0.0, 0.05):
        np.testing.assert_array_equal(heading_fade(on_slot, slot, deadband=deadband), 0.0)


def _neighbour(rng, sched, t, phi, n):
    slot = _slots_at(sched, t, phi)
    q = np.column_stack([slot.pos + _offsets(rng, n, 0.0, 2.0), rng.uniform(-np.pi, np.pi, n)])
    return q, slot


@pytest.mark.parametrize("heading_mode", ["bearing", "axis"])
@pytest.mark.parametrize("p_valid", [1.0, 0.5])
def test_sigma3_jacobian_and_feedforward(p_valid, heading_mode):
    # p_valid < 1: missing neighbours are replaced by the robot's own term, so J and sigma_t
    # scale with the number of valid neighbours (0, 1 or 2), which the differences check.
    edge = np.pi / 2 if heading_mode == "axis" else np.pi
    checked_q = checked_t = 0
    for rng, t, sched, phi, slot, q in _cases(304):
        n = q.shape[0]
        step = 2.0 * np.pi / 21
        q_prev, s_prev = _neighbour(rng, sched, t, phi - step, n)
        q_next, s_next = _neighbour(rng, sched, t, phi + step, n)
        prev_valid = rng.random(n) < p_valid
        next_valid = rng.random(n) < p_valid

        def f(qq, s=slot, qp=q_prev, sp=s_prev, qn=q_next, sn=s_next, pv=prev_valid,
              nv=next_valid):
            return sigma3(qq, s, qp, sp, qn, sn, prev_valid=pv, next_valid=nv,
                          heading_mode=heading_mode).sigma

        task = sigma3(q, slot, q_prev, s_prev, q_next, s_next, prev_valid=prev_valid,
                      next_valid=next_valid, heading_mode=heading_mode)
        # The third component is wrapped once more after the sum (period 2 pi, or pi in
        # "axis" mode); skip near that wrap. The inner wrap of the own term jumps by one
        # period, i.e. by k periods after the factor k, which the outer wrap removes, so it
        # is no singularity.
        keep = np.abs(task.sigma[:, 2]) < edge - WRAP_MARGIN
        keep &= task.sigma[:, 2] > -edge + WRAP_MARGIN
        fd = _fd_jacobian(f, q)
        # J is constant in q, so the difference is exact up to rounding (observed ~1e-9).
        np.testing.assert_allclose(task.J[keep], fd[keep], rtol=0, atol=ATOL_J)
        checked_q += int(keep.sum())

        # sigma_t is documented as the own term's explicit time derivative: the neighbours'
        # terms are held (their time dependence is cancelled by their own motion). So the
        # finite difference moves only the own slot.
        plus, minus = _slots_at(sched, t + H_T, phi), _slots_at(sched, t - H_T, phi)
        keep_t = keep & ~_guard_margin([slot, plus, minus])
        fd_t = (f(q, s=plus) - f(q, s=minus)) / (2.0 * H_T)
        np.testing.assert_allclose(task.sigma_t[keep_t], fd_t[keep_t], rtol=0, atol=1e-6)
        checked_t += int(keep_t.sum())
    assert checked_q >= 200
    assert checked_t >= 200


def test_sigma3_missing_neighbours_add_no_error():
    # A neighbour that is not fresh is replaced by the robot itself: sigma3 = 0 when both are
    # missing, whatever the neighbours' (stale) data say.
    _, _, _, _, slot, q = next(_cases(305))
    rng = np.random.default_rng(305)
    stale = q + rng.normal(size=q.shape)
    none = np.zeros(q.shape[0], bool)
    task = sigma3(q, slot, stale, slot, stale, slot, prev_valid=none, next_valid=none)
    np.testing.assert_allclose(task.sigma, 0.0, atol=1e-12)
    # ... and then it is constant: no Jacobian, no feedforward.
    np.testing.assert_array_equal(task.J, 0.0)
    np.testing.assert_array_equal(task.sigma_t, 0.0)
