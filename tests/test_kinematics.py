"""Differential-drive kinematics, eqs. (1)-(2): known answers and invariants."""

import numpy as np
import pytest
from oracle.nsb import wheel_map, wheel_map_inv

from swarm_agent.core import (
    integrate_unicycle,
    twist_to_wheels,
    wheels_to_twist,
    wrap_angle,
)

HALF_AXLE = 0.1786


def _rk4_reference(q0, wheels, *, dt, half_axle, substeps):
    """Integrate eq. (1) with classical RK4 over ``substeps`` substeps of dt."""
    v, omega = wheels_to_twist(wheels[:, 0], wheels[:, 1], half_axle=half_axle)

    def f(q):
        return np.stack([v * np.cos(q[:, 2]), v * np.sin(q[:, 2]), omega], axis=1)

    q = np.array(q0, dtype=float)
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(q)
        k2 = f(q + 0.5 * h * k1)
        k3 = f(q + 0.5 * h * k2)
        k4 = f(q + h * k3)
        q = q + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return q


def test_wheel_map_times_inverse_is_identity():
    rng = np.random.default_rng(101)
    theta = rng.uniform(-10.0, 10.0, size=500)
    for half_axle in (0.05, HALF_AXLE, 2.0):
        G = wheel_map(theta, half_axle=half_axle)
        Gi = wheel_map_inv(theta, half_axle=half_axle)
        eye = np.broadcast_to(np.eye(3), G.shape)
        np.testing.assert_allclose(G @ Gi, eye, atol=1e-14)
        np.testing.assert_allclose(Gi @ G, eye, atol=1e-14)


def test_wheel_map_of_a_unicycle_motion_is_the_wheel_pair():
    # G q_dot for q_dot = [v cos, v sin, omega] is [v_L, v_R, 0] of twist_to_wheels.
    rng = np.random.default_rng(102)
    theta = rng.uniform(-np.pi, np.pi, size=200)
    v = rng.uniform(-2.0, 2.0, size=200)
    omega = rng.uniform(-5.0, 5.0, size=200)
    qdot = np.stack([v * np.cos(theta), v * np.sin(theta), omega], axis=1)
    phi_dot = np.einsum("nij,nj->ni", wheel_map(theta, half_axle=HALF_AXLE), qdot)
    v_left, v_right = twist_to_wheels(v, omega, half_axle=HALF_AXLE)
    np.testing.assert_allclose(phi_dot[:, 0], v_left, atol=1e-14)
    np.testing.assert_allclose(phi_dot[:, 1], v_right, atol=1e-14)
    np.testing.assert_allclose(phi_dot[:, 2], 0.0, atol=1e-14)


def test_twist_round_trip():
    rng = np.random.default_rng(103)
    v_left, v_right = rng.uniform(-3.0, 3.0, size=(2, 300))
    v, omega = wheels_to_twist(v_left, v_right, half_axle=HALF_AXLE)
    back_left, back_right = twist_to_wheels(v, omega, half_axle=HALF_AXLE)
    np.testing.assert_allclose(back_left, v_left, rtol=0, atol=1e-14)
    np.testing.assert_allclose(back_right, v_right, rtol=0, atol=1e-14)
    v2, omega2 = wheels_to_twist(*twist_to_wheels(v, omega, half_axle=HALF_AXLE),
                                 half_axle=HALF_AXLE)
    np.testing.assert_allclose(v2, v, atol=1e-14)
    np.testing.assert_allclose(omega2, omega, atol=1e-13)


def test_paper_sign_convention():
    # Eq. (1): theta_dot = (v_L - v_R) / (2 l); left faster turns counter-clockwise here.
    v, omega = wheels_to_twist(np.array([1.0]), np.array([0.0]), half_axle=0.25)
    assert v[0] == pytest.approx(0.5)
    assert omega[0] == pytest.approx(1.0 / (2.0 * 0.25))
    v, omega = wheels_to_twist(np.array([0.3]), np.array([0.7]), half_axle=0.2)
    assert omega[0] == pytest.approx((0.3 - 0.7) / 0.4)
    q = integrate_unicycle(np.zeros((1, 3)), np.array([[0.6, 0.4]]), dt=0.1, half_axle=0.2)
    assert q[0, 2] == pytest.approx(0.1 * (0.6 - 0.4) / 0.4)
    assert q[0, 2] > 0.0


def test_wrap_angle_range_and_identity():
    rng = np.random.default_rng(104)
    a = rng.uniform(-50.0, 50.0, size=1000)
    w = wrap_angle(a)
    assert np.all(w >= -np.pi)
    assert np.all(w < np.pi)
    k = (a - w) / (2.0 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)


def test_integrate_unicycle_matches_fine_rk4():
    # RK4 with 1e4 substeps has a global error ~ (dt/1e4)^4, far below the tolerance; the
    # tolerance 1e-10 m (rad) covers rounding accumulated over the 1e4 substeps.
    rng = np.random.default_rng(105)
    n = 64
    q0 = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-3, 3, n)])
    wheels = rng.uniform(-2.2, 2.2, size=(n, 2))
    wheels[0] = [1.0, 1.0]  # straight line
    wheels[1] = [0.5, -0.5]  # turn on the spot
    dt = 0.5
    exact = integrate_unicycle(q0, wheels, dt=dt, half_axle=HALF_AXLE)
    ref = _rk4_reference(q0, wheels, dt=dt, half_axle=HALF_AXLE, substeps=10_000)
    np.testing.assert_allclose(exact[:, :2], ref[:, :2], rtol=0, atol=1e-10)
    np.testing.assert_allclose(wrap_angle(exact[:, 2] - ref[:, 2]), 0.0, atol=1e-10)
    assert np.all((exact[:, 2] >= -np.pi) & (exact[:, 2] < np.pi))


def test_integrate_unicycle_straight_line_is_exact():
    rng = np.random.default_rng(106)
    n = 50
    q0 = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n),
                          rng.uniform(-np.pi, np.pi, n)])
    v = rng.uniform(-2.0, 2.0, n)
    dt = 0.37
    q1 = integrate_unicycle(q0, np.column_stack([v, v]), dt=dt, half_axle=HALF_AXLE)
    np.testing.assert_allclose(q1[:, 0], q0[:, 0] + v * dt * np.cos(q0[:, 2]), atol=1e-14)
    np.testing.assert_allclose(q1[:, 1], q0[:, 1] + v * dt * np.sin(q0[:, 2]), atol=1e-14)
    np.testing.assert_allclose(q1[:, 2], q0[:, 2], atol=1e-15)


def test_constant_wheels_trace_a_circle_of_radius_v_over_omega():
    wheels = np.array([[0.9, 0.5], [-0.3, 0.8], [1.2, -0.4]])
    v, omega = wheels_to_twist(wheels[:, 0], wheels[:, 1], half_axle=HALF_AXLE)
    radius = v / omega  # signed: the centre is at p + radius * [-sin, cos]
    q = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 2.0], [-3.0, 4.0, -1.0]])
    centre = q[:, :2] + radius[:, None] * np.column_stack([-np.sin(q[:, 2]), np.cos(q[:, 2])])
    dt = 0.05
    for _ in range(2000):
        q = integrate_unicycle(q, wheels, dt=dt, half_axle=HALF_AXLE)
        np.testing.assert_allclose(np.linalg.norm(q[:, :2] - centre, axis=1), np.abs(radius),
                                   rtol=0, atol=1e-9)
    # After 2000 steps the heading advanced by omega * t (mod 2 pi).
    theta0 = np.array([0.0, 2.0, -1.0])
    np.testing.assert_allclose(wrap_angle(q[:, 2] - theta0 - omega * 2000 * dt), 0.0,
                               atol=1e-9)
