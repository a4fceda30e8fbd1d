"""Null-space composition, eqs. (7)-(8): projectors, inactive tasks and task 3's reach."""

import numpy as np
import pytest
from oracle.nsb import TaskVelocity, compose, task_velocity, wheel_map, wheel_map_inv
from oracle.tasks import sigma1

from swarm_agent.core import (
    ControllerParams,
    RobotParams,
    control_step,
    get_scenario,
    shape_state,
    slot_angles,
    slots,
)

ROBOT = RobotParams()


def _wheel_maps(theta):
    return (wheel_map(theta, half_axle=ROBOT.half_axle),
            wheel_map_inv(theta, half_axle=ROBOT.half_axle))


@pytest.mark.parametrize("k", [1, 2, 3])
def test_projector_of_a_full_row_rank_task(k):
    rng = np.random.default_rng(400 + k)
    n = 300
    J = rng.normal(size=(n, k, 3)) * rng.uniform(1e-6, 1e3, size=(n, k, 1))  # uneven rows
    assert np.all(np.linalg.matrix_rank(J) == k)
    G, Gi = _wheel_maps(rng.uniform(-np.pi, np.pi, n))
    rhs = rng.normal(size=(n, k))
    tv = task_velocity(J, rhs, np.ones((n, k)), G, Gi)
    P = tv.P
    # Idempotent: P P = P (an oblique projector in wheel space).
    np.testing.assert_allclose(P @ P, P, atol=1e-10)
    # It keeps the task's directions and N = I - P removes them: J G^-1 N = 0.
    JGi = J @ Gi
    np.testing.assert_allclose(JGi @ P, JGi, rtol=1e-10, atol=1e-10 * np.abs(JGi).max())
    N = np.eye(3) - P
    np.testing.assert_allclose(JGi @ N, 0.0, atol=1e-10 * np.abs(JGi).max())
    # The task velocity achieves the task: J q_dot = rhs, q_dot = G^-1 phi_dot.
    qdot = np.einsum("nij,nj->ni", Gi, tv.phi_dot)
    np.testing.assert_allclose(np.einsum("nkj,nj->nk", J, qdot), rhs, rtol=1e-9, atol=1e-9)
    if k == 3:  # J invertible: P = I, so N = 0 (the root of "task 3 never acts").
        np.testing.assert_allclose(P, np.broadcast_to(np.eye(3), P.shape), atol=1e-10)


def test_sigma1_jacobian_has_full_row_rank_and_a_right_inverse():
    rng = np.random.default_rng(410)
    params = ControllerParams()
    n = 300
    q = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    d = rng.uniform(0.3, 1.0, n)
    # bearings within 0.6 rad of a_TOL so that both sigmoid slopes are well away from 0
    alpha = rng.choice([-1.0, 1.0], n) * (params.collision_angle + rng.uniform(-0.6, 0.6, n))
    ang = q[:, 2] + alpha
    obstacle = q[:, :2] + d[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    J1 = sigma1(q, obstacle, params=params).J
    assert np.all(np.linalg.matrix_rank(J1) == 2)
    eye2 = np.broadcast_to(np.eye(2), (n, 2, 2))
    np.testing.assert_allclose(J1 @ np.linalg.pinv(J1), eye2, atol=1e-9)
    G, Gi = _wheel_maps(q[:, 2])
    tv = task_velocity(J1, rng.normal(size=(n, 2)), np.ones((n, 2)), G, Gi)
    np.testing.assert_allclose(tv.P @ tv.P, tv.P, atol=1e-10)


@pytest.mark.parametrize("distance", [1.1, 1.5, 4.0, 1e3])
def test_inactive_task1_has_a_zero_projector(distance):
    params = ControllerParams()
    assert distance >= params.collision_activation
    rng = np.random.default_rng(420)
    n = 50
    q = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    ang = rng.uniform(-np.pi, np.pi, n)
    obstacle = q[:, :2] + distance * np.column_stack([np.cos(ang), np.sin(ang)])
    for obs in (obstacle, np.full((n, 2), np.nan)):
        T1 = sigma1(q, obs, params=params)
        np.testing.assert_array_equal(T1.activation, 0.0)
        G, Gi = _wheel_maps(q[:, 2])
        tv = task_velocity(T1.J, params.collision_gain * (1.0 - T1.sigma), T1.activation, G, Gi)
        np.testing.assert_array_equal(tv.P, 0.0)
        np.testing.assert_array_equal(tv.phi_dot, 0.0)


def test_task1_projector_fades_continuously_at_the_activation_edge():
    # The smooth activation makes P1 -> 0 as d -> collision_activation: no jump in the command.
    params = ControllerParams()
    q = np.zeros((1, 3))
    norms = []
    for gap in (1e-1, 1e-2, 1e-3, 1e-6):
        obstacle = np.array([[params.collision_activation - gap, 0.0]])
        T1 = sigma1(q, obstacle, params=params)
        G, Gi = _wheel_maps(q[:, 2])
        tv = task_velocity(T1.J, 1.0 - T1.sigma, T1.activation, G, Gi)
        norms.append(np.linalg.norm(tv.P))
    assert norms == sorted(norms, reverse=True)
    assert norms[-1] < 1e-9


def _team(n, rng, *, spread):
    """Poses of an S1 team near its slots (t = 0) and the shape."""
    shape = shape_state(get_scenario("S1").schedule, 0.0)
    st = slots(shape, slot_angles(n), scale_floor=1e-9)
    q = np.column_stack([st.pos + rng.uniform(-spread, spread, (n, 2)),
                         st.theta + rng.uniform(-1.0, 1.0, n)])
    return q, shape


@pytest.mark.parametrize("gains", ["fixed", "oracle"])
def test_far_obstacle_does_not_change_the_command(ring_input, gains):
    # The controller widens task 1's activation distance with the closing speed that the
    # lower tasks would produce (collision_activation + collision_headway * closing); 50 m
    # is beyond it for any command below 80 m/s.
    rng = np.random.default_rng(430)
    q, shape = _team(21, rng, spread=0.5)
    ang = rng.uniform(-np.pi, np.pi, 21)
    far = q[:, :2] + rng.uniform(50.0, 100.0, (21, 1)) * np.column_stack([np.cos(ang),
                                                                          np.sin(ang)])
    for composition in ("paper", "soft", "position_first"):
        params = ControllerParams(gains=gains, composition=composition)
        with_obstacle, d1 = control_step(ring_input(q, obstacle=far), shape, params=params,
                                         robot=ROBOT)
        without, d0 = control_step(ring_input(q), shape, params=params, robot=ROBOT)
        np.testing.assert_array_equal(with_obstacle, without)
        np.testing.assert_array_equal(d1.contrib, d0.contrib)
        assert not d1.task1_active.any()
        np.testing.assert_array_equal(d1.contrib[:, 0], 0.0)


def _displaced_neighbour_case(ring_input):
    """Robot 0 is 0.5 m off its slot; its neighbour 1 is displaced too, so sigma3 != 0."""
    n = 21
    shape = shape_state(get_scenario("S1").schedule, 0.0)
    st = slots(shape, slot_angles(n), scale_floor=1e-9)
    q = np.column_stack([st.pos, st.theta])
    q[0] += [0.3, -0.4, 0.4]
    q[1] += [-0.6, 0.5, -0.8]
    return ring_input(q), shape


def test_paper_composition_blocks_task3(ring_input):
    inp, shape = _displaced_neighbour_case(ring_input)
    for gains in ("fixed", "oracle"):
        _, diag = control_step(inp, shape, params=ControllerParams(gains=gains), robot=ROBOT)
        assert np.linalg.norm(diag.sigma3_err[0]) > 0.1
        assert diag.contrib[0, 1] > 0.1
        assert diag.contrib[0, 2] < 1e-9


def test_paper_composition_blocks_task3_at_random_configurations(ring_input):
    # J2 is 3x3 and invertible whenever the robot is off its slot, so N2 = I - P2 = 0.
    rng = np.random.default_rng(440)
    checked = 0
    for _ in range(20):
        q, shape = _team(21, rng, spread=1.0)
        _, diag = control_step(ring_input(q), shape, params=ControllerParams(gains="fixed"),
                               robot=ROBOT)
        off = np.linalg.norm(diag.q_d[:, :2] - q[:, :2], axis=1) > 0.05
        assert np.all(np.abs(diag.sigma3_err[off]).max(axis=1) > 0.0)
        assert np.all(diag.contrib[off, 2] < 1e-9)
        checked += int(off.sum())
    assert checked >= 300


@pytest.mark.parametrize("composition", ["soft", "position_first"])
def test_variant_compositions_let_task3_act(ring_input, composition):
    inp, shape = _displaced_neighbour_case(ring_input)
    params = ControllerParams(gains="fixed", composition=composition)
    _, diag = control_step(inp, shape, params=params, robot=ROBOT)
    assert np.linalg.norm(diag.sigma3_err[0]) > 0.1
    assert diag.contrib[0, 2] > 1e-2  # m/s, against < 1e-9 for "paper"


def test_soft_composition_scales_task2_projector(ring_input):
    # N2 = I - alpha P2 with P2 = I (J2 invertible): task 3 passes with weight 1 - alpha.
    inp, shape = _displaced_neighbour_case(ring_input)
    c = {}
    for alpha in (0.25, 0.5, 1.0):
        params = ControllerParams(gains="fixed", composition="soft", soft_alpha=alpha)
        _, diag = control_step(inp, shape, params=params, robot=ROBOT)
        c[alpha] = diag.contrib[0, 2]
    assert c[0.25] == pytest.approx(3.0 * c[0.5] / 2.0, rel=1e-9)
    assert c[1.0] < 1e-9


def test_compose_is_eq8():
    rng = np.random.default_rng(450)
    n = 40
    tvs = [TaskVelocity(phi_dot=rng.normal(size=(n, 3)), P=rng.normal(size=(n, 3, 3)))
           for _ in range(3)]
    phi_dot, contrib = compose(*tvs, alpha2=0.7)
    eye = np.eye(3)
    N1, N2 = eye - tvs[0].P, eye - 0.7 * tvs[1].P
    c3 = np.einsum("nij,nj->ni", N1, np.einsum("nij,nj->ni", N2, tvs[2].phi_dot))
    c2 = np.einsum("nij,nj->ni", N1, tvs[1].phi_dot)
    np.testing.assert_allclose(phi_dot, tvs[0].phi_dot + c2 + c3, atol=1e-12)
    np.testing.assert_allclose(contrib[:, 2], np.linalg.norm(c3[:, :2], axis=1), atol=1e-12)
    np.testing.assert_allclose(contrib[:, 1], np.linalg.norm(c2[:, :2], axis=1), atol=1e-12)
