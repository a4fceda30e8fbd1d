"""The saturation guard and the controller's output contract, as hypothesis properties.

Whatever reaches :func:`control_step` (NaN, infinity, huge values, a shape out of range), the
wheel command is finite and within ``RobotParams().wheel_max_speed``.
"""

from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from oracle.saturation import saturate

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    ShapeSchedule,
    control_step,
    get_scenario,
    shape_state,
    slot_angles,
)

ROBOT = RobotParams()
LIMIT = ROBOT.wheel_max_speed
SETTINGS = settings(max_examples=300, deadline=None)
# control_step runs under 8 parametrisations per property; 150 examples each keeps the file
# near 15 s.
STEP_SETTINGS = settings(max_examples=150, deadline=None)

any_float = st.floats(allow_nan=True, allow_infinity=True)
sane_float = st.floats(-20.0, 20.0)
mixed_float = st.one_of(sane_float, any_float)


def _shipped_rulebase():
    if not resources.files("swarm_agent.core").joinpath("data", "rulebase.json").is_file():
        return None
    from swarm_agent.rulebase_io import load_rulebase

    return load_rulebase()


SHIPPED = _shipped_rulebase()


# --- saturate ---------------------------------------------------------------------------

@SETTINGS
@given(wheels=hnp.arrays(np.float64, st.tuples(st.integers(1, 8), st.just(2)),
                         elements=mixed_float),
       limit=st.floats(1e-3, 1e3))
def test_saturate_output_is_finite_and_bounded(wheels, limit):
    out, saturated, invalid = saturate(wheels, limit=limit)
    assert out.shape == wheels.shape
    assert np.all(np.isfinite(out))
    assert np.all(np.abs(out) <= limit)
    finite = np.all(np.isfinite(wheels), axis=1)
    np.testing.assert_array_equal(invalid, ~finite)
    np.testing.assert_array_equal(out[invalid], 0.0)
    peak = np.max(np.abs(wheels), axis=1)
    inside = finite & (peak <= limit)
    np.testing.assert_array_equal(out[inside], wheels[inside])  # untouched
    np.testing.assert_array_equal(saturated, finite & (peak > limit))


@SETTINGS
@given(wheels=hnp.arrays(np.float64, st.tuples(st.integers(1, 8), st.just(2)),
                         elements=st.one_of(sane_float, st.floats(-1e308, 1e308))),
       limit=st.floats(1e-3, 1e3))
def test_saturate_keeps_the_wheel_ratio(wheels, limit):
    out, saturated, _ = saturate(wheels, limit=limit)
    s = saturated
    if not s.any():
        return
    peak = np.max(np.abs(wheels[s]), axis=1)
    # The larger wheel lands on the limit, and the pair keeps its direction: out / limit
    # equals wheels / peak. The absolute tolerance on these unit-scale numbers covers the
    # rounding of a scale factor that may be subnormal for peaks near 1e308.
    np.testing.assert_allclose(np.max(np.abs(out[s]), axis=1), limit, rtol=1e-12)
    np.testing.assert_allclose(out[s] / limit, wheels[s] / peak[:, None], rtol=0, atol=1e-9)
    # Where both wheels are well away from 0, the ratio v_L / v_R itself is kept.
    both = np.min(np.abs(wheels[s]), axis=1) > 1e-6 * peak
    if both.any():
        np.testing.assert_allclose(out[s][both, 0] / out[s][both, 1],
                                   wheels[s][both, 0] / wheels[s][both, 1], rtol=1e-9)


def test_saturate_known_answer():
    out, saturated, invalid = saturate(np.array([[4.4, 1.1], [-3.3, 2.2], [1.0, -1.0],
                                                 [np.nan, 0.5], [np.inf, 1.0]]), limit=2.2)
    np.testing.assert_allclose(out, [[2.2, 0.55], [-2.2, 2.2 * 2.2 / 3.3], [1.0, -1.0],
                                     [0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(saturated, [True, True, False, False, False])
    np.testing.assert_array_equal(invalid, [False, False, False, True, True])


# --- control_step -----------------------------------------------------------------------

_IN_RANGE = shape_state(get_scenario("S3").schedule, 17.0)
_FIELDS = {
    "t": st.one_of(st.floats(0.0, 1e3), any_float),
    "a": st.one_of(st.floats(0.1, 20.0), any_float),
    "b": st.one_of(st.floats(0.1, 20.0), any_float),
    "m": st.one_of(st.floats(0.05, 20.0), any_float),
    "star_offset": st.one_of(st.floats(-1.0, 1.0), any_float),
    "star_lobes": st.integers(-100, 100),
    "center": st.tuples(mixed_float, mixed_float),
    "rotation": mixed_float,
    "a_dot": mixed_float,
    "b_dot": mixed_float,
    "m_dot": mixed_float,
    "star_offset_dot": mixed_float,
    "center_dot": st.tuples(mixed_float, mixed_float),
    "rotation_rate": mixed_float,
}


@st.composite
def shapes(draw):
    """A ShapeState whose fields are each in range, or anything a float can be."""
    changes = {}
    for name, strategy in _FIELDS.items():
        if draw(st.booleans()):
            changes[name] = draw(strategy)
    return _IN_RANGE._replace(**changes)


@st.composite
def control_inputs(draw, n):
    def arr(*shape):
        return draw(hnp.arrays(np.float64, shape, elements=mixed_float))

    def flags():
        return draw(hnp.arrays(np.bool_, (n,)))

    phi = slot_angles(n)
    if draw(st.booleans()):
        phi = arr(n)
    return ControlInput(q=arr(n, 3), wheels=arr(n, 2), phi=phi, q_prev=arr(n, 3),
                        phi_prev=np.roll(phi, 1), prev_valid=flags(), q_next=arr(n, 3),
                        phi_next=np.roll(phi, -1), next_valid=flags(), obstacle=arr(n, 2))


GAINS = [
    "fixed",
    "oracle",
    "fuzzy-random",
    pytest.param("fuzzy-shipped", marks=pytest.mark.skipif(
        SHIPPED is None, reason="no shipped rule base (swarm_agent/core/data/rulebase.json)")),
]


def _params_and_rulebase(gains, composition, random_rulebase):
    if gains == "fuzzy-random":
        return ControllerParams(gains="fuzzy", composition=composition), random_rulebase
    if gains == "fuzzy-shipped":
        return ControllerParams(gains="fuzzy", composition=composition), SHIPPED
    return ControllerParams(gains=gains, composition=composition), None


def _assert_safe(wheels, n):
    assert wheels.shape == (n, 2)
    assert np.all(np.isfinite(wheels))
    assert np.all(np.abs(wheels) <= LIMIT)


@pytest.mark.parametrize("n", [1, 5])
@pytest.mark.parametrize("gains", GAINS)
@STEP_SETTINGS
@given(data=st.data(), shape=shapes(),
       composition=st.sampled_from(["paper", "soft", "position_first"]))
def test_control_step_output_is_always_safe(n, gains, random_rulebase, data, shape,
                                            composition):
    inp = data.draw(control_inputs(n))
    params, rulebase = _params_and_rulebase(gains, composition, random_rulebase)
    # numpy warns about arithmetic on inf and NaN that the guard then discards; the property
    # is about the command, so the warnings are silenced here (not in the in-range test
    # below, where none may occur).
    with np.errstate(all="ignore"):
        wheels, diag = control_step(inp, shape, params=params, robot=ROBOT, rulebase=rulebase)
    _assert_safe(wheels, n)
    bad = ~np.all(np.isfinite(inp.q), axis=1) | ~np.isfinite(inp.phi)
    assert np.all(diag.invalid[bad])
    np.testing.assert_array_equal(wheels[bad], 0.0)


@st.composite
def sane_cases(draw, n):
    """Finite inputs in the ranges a running system sees, and a valid schedule."""
    base = draw(st.sampled_from(["S1", "S2", "S3", "S4"]))
    sched = get_scenario(base).schedule
    if draw(st.booleans()):
        sched = ShapeSchedule(**{**sched.to_dict(), "center_vx": draw(st.floats(-1, 1)),
                                 "rotation_rate": draw(st.floats(-0.5, 0.5))})
    t = draw(st.floats(0.0, 1e3))
    q = draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-30.0, 30.0)))
    near = draw(hnp.arrays(np.float64, (n, 2), elements=st.floats(-1.5, 1.5)))
    obstacle = np.where(draw(hnp.arrays(np.bool_, (n, 1))), q[:, :2] + near, np.nan)
    wheels = draw(hnp.arrays(np.float64, (n, 2), elements=st.floats(-LIMIT, LIMIT)))
    phi = slot_angles(n)
    valid = np.full(n, n > 1)
    inp = ControlInput(q=q, wheels=wheels, phi=phi, q_prev=np.roll(q, 1, axis=0),
                       phi_prev=np.roll(phi, 1), prev_valid=valid,
                       q_next=np.roll(q, -1, axis=0), phi_next=np.roll(phi, -1),
                       next_valid=valid, obstacle=obstacle)
    return inp, shape_state(sched, t)


@pytest.mark.parametrize("n", [1, 5])
@pytest.mark.parametrize("gains", GAINS)
@STEP_SETTINGS
@given(data=st.data(), composition=st.sampled_from(["paper", "soft", "position_first"]))
def test_control_step_in_range_is_safe_and_warning_free(n, gains, random_rulebase, data,
                                                        composition):
    inp, shape = data.draw(sane_cases(n))
    params, rulebase = _params_and_rulebase(gains, composition, random_rulebase)
    # filterwarnings = error: any RuntimeWarning here fails the test.
    wheels, diag = control_step(inp, shape, params=params, robot=ROBOT, rulebase=rulebase)
    _assert_safe(wheels, n)
    assert not diag.invalid.any()


@pytest.mark.parametrize("offset", [(0.0, 1.23842225e-169), (1e-12, -3e-13), (0.0, 0.0)])
@pytest.mark.parametrize("gains", GAINS)
def test_a_robot_within_a_nanometre_is_dead_ahead_not_invalid(offset, gains, random_rulebase):
    # Hypothesis found (2026-12-25) a sensed robot 1.2e-169 m away: d^2 underflowed, the
    # clamp of d^2 alone shrank eq. (9)'s distance row to ~d / 1e-9, its normalisation blew
    # task 1's velocity up to inf, and the guard stopped the robot flagged invalid. Within
    # a nanometre the direction is rounding: the robot is taken dead ahead, at 1 nm.
    n = 5
    params, rulebase = _params_and_rulebase(gains, "paper", random_rulebase)
    q = np.zeros((n, 3))  # the example's: every robot at the origin
    obstacle = np.full((n, 2), np.nan)
    obstacle[0] = q[0, :2] + np.array(offset)
    phi = slot_angles(n)
    valid = np.full(n, True)
    inp = ControlInput(q=q, wheels=np.zeros((n, 2)), phi=phi, q_prev=np.roll(q, 1, axis=0),
                       phi_prev=np.roll(phi, 1), prev_valid=valid,
                       q_next=np.roll(q, -1, axis=0), phi_next=np.roll(phi, -1),
                       next_valid=valid, obstacle=obstacle)
    wheels, diag = control_step(inp, shape_state(get_scenario("S1").schedule, 0.0),
                                params=params, robot=ROBOT, rulebase=rulebase)
    _assert_safe(wheels, n)
    assert not diag.invalid.any()
    assert np.all(np.isfinite(diag.raw_peak))
    assert diag.task1_active[0]


@pytest.mark.parametrize("field", ["rotation", "t", "a", "m", "center", "m_dot"])
@pytest.mark.parametrize("value", [np.inf, -np.inf, np.nan])
def test_nonfinite_shape_gives_stops(ring_input, field, value):
    # e.g. shape_state(schedule, t=inf) with a rotation rate has rotation = inf, which
    # math.cos in slots() would reject with a ValueError.
    shape = shape_state(get_scenario("S1").schedule, 0.0)
    shape = shape._replace(**{field: (value, 0.0) if field == "center" else value})
    q = np.array([[8.0, 0.5, 0.1], [0.0, 10.0, 1.0], [-8.0, 0.0, 3.0]])
    wheels, diag = control_step(ring_input(q), shape, params=ControllerParams(gains="fixed"),
                                robot=ROBOT)
    np.testing.assert_array_equal(wheels, 0.0)
    assert diag.invalid.all()
