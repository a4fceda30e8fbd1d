"""The feasibility bound of the adapted gains (ControllerParams.gain_bound).

Far from their slots, TS or fixed gains ask for more than the wheels give; the bound scales
Lambda_2 and Lambda_3 by the largest common factor that keeps the composed command inside
``saturation_margin * wheel_max_speed``, so the saturation guard has nothing left to clip.
"""

import numpy as np
import pytest
from oracle.reference import reference_control_step

from swarm_agent.core import ControlInput, ControllerParams, RobotParams, ShapeSchedule, control_step, shape_state

ROBOT = RobotParams()
SHAPE = shape_state(ShapeSchedule(a_i=8.0, a_f=8.0, b_i=10.0, b_f=10.0, profile="step"), 0.0)


def _far_team(rng, n):
    q = np.column_stack([rng.uniform(-30.0, 30.0, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    phi = 2.0 * np.pi * np.arange(n) / n
    prev, nxt = (np.arange(n) - 1) % n, (np.arange(n) + 1) % n
    return ControlInput(q=q, wheels=rng.uniform(-2.0, 2.0, (n, 2)), phi=phi, q_prev=q[prev],
                        phi_prev=phi[prev], prev_valid=np.ones(n, bool), q_next=q[nxt],
                        phi_next=phi[nxt], next_valid=np.ones(n, bool),
                        obstacle=np.full((n, 2), np.nan))


@pytest.mark.parametrize("composition", ["paper", "soft"])
def test_bound_removes_saturation_that_fixed_gains_cause(composition):
    rng = np.random.default_rng(7)
    inp = _far_team(rng, 200)
    unbounded = ControllerParams(gains="fixed", fixed_gain=2.0, composition=composition,
                                 gain_bound=False)
    _, d0 = control_step(inp, SHAPE, params=unbounded, robot=ROBOT)
    assert d0.saturated.sum() > 50  # far slots: the plain gains saturate most robots
    bounded = unbounded.replace(gain_bound=True)
    w1, d1 = control_step(inp, SHAPE, params=bounded, robot=ROBOT)
    assert not d1.saturated.any()
    assert np.array_equal(d1.gain_bounded, d0.saturated | d1.gain_bounded)
    margin = bounded.saturation_margin * ROBOT.wheel_max_speed
    assert np.abs(w1).max() <= margin + 1e-9
    # Where it acts, it scales both gain vectors by one factor in (0, 1).
    s = d1.lam2[d1.gain_bounded, 0] / 2.0
    assert np.all((s > 0.0) & (s < 1.0))
    np.testing.assert_allclose(d1.lam3[d1.gain_bounded, 0], s * 1.0, rtol=1e-12)
    ref_w, ref_d = reference_control_step(inp, SHAPE, params=bounded, robot=ROBOT)
    np.testing.assert_allclose(w1, ref_w, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(d1.gain_bounded, ref_d.gain_bounded)


def test_bound_leaves_feasible_commands_alone():
    rng = np.random.default_rng(8)
    inp = _far_team(rng, 50)
    near = inp._replace(q=np.column_stack([8.0 * np.cos(inp.phi), 10.0 * np.sin(inp.phi),
                                           inp.phi + np.pi / 2]) + rng.normal(0, 0.05, (50, 3)))
    p = ControllerParams(gains="fixed")
    w_on, d_on = control_step(near, SHAPE, params=p, robot=ROBOT)
    w_off, _ = control_step(near, SHAPE, params=p.replace(gain_bound=False), robot=ROBOT)
    assert not d_on.gain_bounded.any()
    np.testing.assert_array_equal(w_on, w_off)


def test_in_a_mixed_team_only_the_robots_beyond_the_margin_are_bounded():
    """The scale is 1 wherever the command at the full gains keeps the margin, robot by robot."""
    rng = np.random.default_rng(9)
    far = _far_team(rng, 40)
    q = far.q.copy()
    q[::2] = np.column_stack([8.0 * np.cos(far.phi[::2]), 10.0 * np.sin(far.phi[::2]),
                              far.phi[::2] + np.pi / 2]) + rng.normal(0, 0.05, (20, 3))
    inp = far._replace(q=q, q_prev=q[(np.arange(40) - 1) % 40], q_next=q[(np.arange(40) + 1) % 40])
    p = ControllerParams(gains="fixed", fixed_gain=2.0)
    w_on, d_on = control_step(inp, SHAPE, params=p, robot=ROBOT)
    w_off, d_off = control_step(inp, SHAPE, params=p.replace(gain_bound=False), robot=ROBOT)
    margin = p.saturation_margin * ROBOT.wheel_max_speed
    inside = np.all(np.abs(w_off) <= margin, axis=1)
    assert 5 < inside.sum() < 35  # some robots within the margin, some beyond
    np.testing.assert_array_equal(d_on.gain_bounded, ~inside)
    np.testing.assert_array_equal(w_on[inside], w_off[inside])
    np.testing.assert_array_equal(d_on.lam2[inside], d_off.lam2[inside])
    assert np.abs(w_on).max() <= margin + 1e-9
