"""Superellipse shapes and their schedules, eqs. (11), (20)-(23)."""

import dataclasses
import math

import numpy as np
import pytest

from swarm_agent.core import (
    ShapeSchedule,
    get_scenario,
    min_slot_spacing,
    shape_state,
    signed_power,
    slot_angles,
    slots,
)

FLOOR = 0.05


def test_signed_power_is_real_and_odd_for_non_integer_m():
    rng = np.random.default_rng(201)
    x = rng.uniform(-1.0, 1.0, size=1000)
    for m in (0.2, 1.5, 2.0 / 3.0, 7.3):
        y = signed_power(x, m)
        assert y.dtype == np.float64
        assert np.all(np.isfinite(y))
        np.testing.assert_array_equal(np.sign(y), np.sign(x))
        np.testing.assert_allclose(np.abs(y), np.abs(x) ** m, rtol=1e-15)
        np.testing.assert_allclose(signed_power(-x, m), -y, rtol=1e-15)
    np.testing.assert_allclose(signed_power(x, 3.0), x**3, rtol=1e-14)
    assert signed_power(np.array([0.0]), 0.2)[0] == 0.0


@pytest.mark.parametrize("m", [1.0, 2.0, 0.2, 0.5, 3.0])
def test_slots_lie_on_the_superellipse(m):
    # p = (a C, b S) with C = sgn(cos)|cos|^m, so |x/a|^(2/m) + |y/b|^(2/m) = cos^2 + sin^2.
    rng = np.random.default_rng(202)
    phi = rng.uniform(0.0, 2.0 * np.pi, size=500)
    a, b = 8.0, 10.0
    st = shape_state(ShapeSchedule(a_i=a, a_f=a, b_i=b, b_f=b, m_i=m, m_f=m, profile="step"), 0.0)
    p = slots(st, phi, scale_floor=FLOOR).pos
    lhs = np.abs(p[:, 0] / a) ** (2.0 / m) + np.abs(p[:, 1] / b) ** (2.0 / m)
    np.testing.assert_allclose(lhs, 1.0, atol=1e-12)
    if m == 1.0:  # the ellipse of S1
        np.testing.assert_allclose((p[:, 0] / a) ** 2 + (p[:, 1] / b) ** 2, 1.0, atol=1e-12)


def test_slots_follow_centre_and_rotation():
    rng = np.random.default_rng(203)
    phi = rng.uniform(0.0, 2.0 * np.pi, size=200)
    sched = ShapeSchedule(a_i=3.0, a_f=3.0, b_i=5.0, b_f=5.0, m_i=0.5, m_f=0.5, profile="step",
                          center_x=1.0, center_y=-2.0, center_vx=0.2, center_vy=0.1,
                          rotation=0.3, rotation_rate=0.05)
    t = 7.0
    st = shape_state(sched, t)
    s = slots(st, phi, scale_floor=FLOOR)
    psi = 0.3 + 0.05 * t
    c = np.array([1.0 + 0.2 * t, -2.0 + 0.1 * t])
    rot_t = np.array([[np.cos(psi), np.sin(psi)], [-np.sin(psi), np.cos(psi)]])
    local = (s.pos - c) @ rot_t.T
    lhs = np.abs(local[:, 0] / 3.0) ** 4 + np.abs(local[:, 1] / 5.0) ** 4
    np.testing.assert_allclose(lhs, 1.0, atol=1e-12)
    np.testing.assert_allclose(s.theta, phi + psi, atol=1e-15)
    np.testing.assert_allclose(s.theta_dot, 0.05, atol=0)


def _moving(schedule):
    """The same schedule on a drifting, turning frame (beyond the paper)."""
    return dataclasses.replace(schedule, center_x=0.5, center_y=-1.0, center_vx=0.3,
                               center_vy=-0.2, rotation=0.4, rotation_rate=0.07)


SCHEDULES = {
    "S2": get_scenario("S2").schedule,
    "S3": get_scenario("S3").schedule,
    "S4": get_scenario("S4").schedule,
    "S2-moving": _moving(get_scenario("S2").schedule),
    "S3-moving": _moving(get_scenario("S3").schedule),
    "S4-moving": _moving(get_scenario("S4").schedule),
    "linear-moving": _moving(ShapeSchedule(a_i=4.0, a_f=6.0, b_i=5.0, b_f=3.0, m_i=0.6,
                                           m_f=1.8, star_offset_i=0.5, star_offset_f=-1.0,
                                           star_lobes=3, tau=40.0, profile="linear")),
}


@pytest.mark.parametrize("name", list(SCHEDULES))
def test_slot_velocity_is_the_time_derivative_of_slot_position(name):
    # Central difference with h = 1e-4 s: truncation h^2/6 |p'''| is below 1e-10 m/s for
    # tau = 40-60 s and rates <= 0.3; rounding is eps |p| / h ~ 1e-10 m/s for |p| up to
    # ~60 m (the drifting centre). Observed: <= 1.5e-10 m/s. Hence atol = 1e-8 m/s.
    # Times avoid the kinks of the profiles (t0 and t0 + tau).
    sched = SCHEDULES[name]
    rng = np.random.default_rng(204)
    phi = rng.uniform(0.0, 2.0 * np.pi, size=64)
    h = 1e-4
    times = rng.uniform(0.5, 200.0, size=25)
    if sched.profile == "linear":
        times = times[np.abs(times - sched.tau) > 1.0]
    for t in times:
        s = slots(shape_state(sched, t), phi, scale_floor=FLOOR)
        plus = slots(shape_state(sched, t + h), phi, scale_floor=FLOOR)
        minus = slots(shape_state(sched, t - h), phi, scale_floor=FLOOR)
        np.testing.assert_allclose(s.vel, (plus.pos - minus.pos) / (2 * h), rtol=0, atol=1e-8)
        np.testing.assert_allclose(s.theta_dot, (plus.theta - minus.theta) / (2 * h),
                                   rtol=0, atol=1e-8)
        # The guarded scale is piecewise smooth; compare away from the floor's threshold.
        held = np.abs(np.abs(plus.scale) - FLOOR) < 1e-3
        held |= np.abs(np.abs(minus.scale) - FLOOR) < 1e-3
        fd = (plus.scale - minus.scale) / (2 * h)
        np.testing.assert_allclose(s.scale_dot[~held], fd[~held], rtol=0, atol=1e-8)


def test_scale_guard_floors_the_inverted_scaling():
    phi = np.concatenate([
        slot_angles(21),
        np.array([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi, 1e-3, 0.5 * np.pi + 1e-3]),
        np.random.default_rng(205).uniform(0.0, 2.0 * np.pi, size=500),
    ])
    for m in (0.2, 1.0, 2.0):
        for floor in (0.01, 0.05, 0.3):
            st = shape_state(ShapeSchedule(m_i=m, m_f=m, profile="step"), 0.0)
            s = slots(st, phi, scale_floor=floor)
            C = signed_power(np.cos(phi), m)
            S = signed_power(np.sin(phi), m)
            assert np.all(np.abs(s.scale) >= floor)
            for true, guarded in ((C, s.scale[:, 0]), (S, s.scale[:, 1])):
                big = np.abs(true) >= floor
                np.testing.assert_array_equal(guarded[big], true[big])
                small = ~big
                np.testing.assert_array_equal(np.abs(guarded[small]), floor)
                # sign kept; sign of an exact 0 is +1
                np.testing.assert_array_equal(np.sign(guarded[small]),
                                              np.where(true[small] < 0.0, -1.0, 1.0))
            # The guard is in A^-1 only: positions use the true C and S.
            np.testing.assert_allclose(s.pos, np.column_stack([8.0 * C, 10.0 * S]), atol=1e-14)


def test_scale_dot_is_zero_where_the_guard_holds():
    st = shape_state(get_scenario("S3").schedule, 20.0)
    assert st.m_dot != 0.0
    phi = np.array([0.0, 0.5 * np.pi, np.pi, 1e-4])
    s = slots(st, phi, scale_floor=FLOOR)
    held = np.abs(s.scale) == FLOOR
    assert held.any()
    np.testing.assert_array_equal(s.scale_dot[held], 0.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("m_i", 0.0),
        ("m_f", -1.0),
        ("m_i", 25.0),
        ("a_i", -1.0),
        ("a_f", 0.0),
        ("b_i", -2.0),
        ("b_f", -1e-9),
        ("a_i", math.nan),
        ("b_f", math.inf),
        ("m_f", math.nan),
        ("tau", math.nan),
        ("tau", 0.0),
        ("center_x", math.nan),
        ("rotation", math.inf),
        ("rotation_rate", 5.0),
        ("center_vx", 50.0),
        ("star_lobes", 2.5),
        ("star_lobes", -1),
        ("star_offset_i", 9.0),
        ("a_i", True),
        ("profile", "cubic"),
        ("profile", ""),
    ],
)
def test_schedule_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ShapeSchedule(**{field: value})


def test_schedule_round_trips_through_dict_and_rejects_unknown_keys():
    sched = SCHEDULES["linear-moving"]
    assert ShapeSchedule.from_dict(sched.to_dict()) == sched
    with pytest.raises(ValueError, match="bogus"):
        ShapeSchedule.from_dict({**sched.to_dict(), "bogus": 1.0})


def test_schedule_profiles_reach_the_final_values():
    base = dict(a_i=4.0, a_f=6.0, b_i=5.0, b_f=3.0, m_i=2.0, m_f=0.2, tau=10.0, t0=2.0)
    for profile in ("exp", "linear", "step"):
        sched = ShapeSchedule(**base, profile=profile)
        before = shape_state(sched, 1.0)
        assert (before.a, before.b, before.m) == (4.0, 5.0, 2.0)
        assert (before.a_dot, before.b_dot, before.m_dot) == (0.0, 0.0, 0.0)
        late = shape_state(sched, 2.0 + 50.0 * 10.0)
        assert late.a == pytest.approx(6.0, abs=1e-12)
        assert late.m == pytest.approx(0.2, abs=1e-12)
    # Eq. (20): a(t) = a_f + (a_i - a_f) exp(-(t - t0) / tau).
    st = shape_state(ShapeSchedule(**base, profile="exp"), 7.0)
    assert st.a == pytest.approx(6.0 + (4.0 - 6.0) * math.exp(-0.5), rel=1e-15)
    assert st.a_dot == pytest.approx((6.0 - 4.0) * math.exp(-0.5) / 10.0, rel=1e-15)


def test_min_slot_spacing_of_21_robots_matches_paper_notes():
    # PAPER-NOTES: 0.44 m on the S3 diamond (m = 2) and 0.72 m on the rounded rectangle
    # (m = 1/5). The notes give two digits, so the tolerance is half a unit of the last one.
    diamond = ShapeSchedule(a_i=8.0, a_f=8.0, b_i=10.0, b_f=10.0, m_i=2.0, m_f=2.0,
                            profile="step")
    rounded = dataclasses.replace(diamond, m_i=0.2, m_f=0.2)
    d_diamond = min_slot_spacing(shape_state(diamond, 0.0), 21)
    d_rounded = min_slot_spacing(shape_state(rounded, 0.0), 21)
    assert d_diamond == pytest.approx(0.44, abs=0.005)
    assert d_rounded == pytest.approx(0.72, abs=0.005)
    # Known answer: the closest pair straddles phi = pi, at (-a cos^2, +-b sin^2) of pi/21,
    # so the spacing is 2 b sin^2(pi / 21).
    assert d_diamond == pytest.approx(2.0 * 10.0 * math.sin(math.pi / 21) ** 2, rel=1e-12)
    # S3 runs from one to the other.
    s3 = get_scenario("S3").schedule
    assert min_slot_spacing(shape_state(s3, 0.0), 21) == pytest.approx(d_diamond, rel=1e-12)
    assert min_slot_spacing(shape_state(s3, 1e4), 21) == pytest.approx(d_rounded, rel=1e-9)
    assert min_slot_spacing(shape_state(s3, 0.0), 1) == math.inf


def test_slot_angles():
    phi = slot_angles(7)
    np.testing.assert_allclose(phi, 2.0 * np.pi * np.arange(7) / 7)
    with pytest.raises(ValueError, match="team size"):
        slot_angles(0)
