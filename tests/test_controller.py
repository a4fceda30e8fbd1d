"""Invariants of the whole controller: rest on the slots, convergence, batch = single robot.

Also the hosts' helpers around it: emulated sensing and the Table 1 figures.
"""

import numpy as np
import pytest

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    closest_robot,
    control_step,
    get_scenario,
    integrate_unicycle,
    pairwise_distances,
    per_robot_table1,
    shape_state,
    slot_angles,
    slots,
    team_table1,
    wrap_angle,
)
from world_sim.engine import simulate

ROBOT = RobotParams()
DT = 0.05
S1 = get_scenario("S1")  # static ellipse a = 8 m, b = 10 m, profile "step"


def _on_slots(n):
    st = slots(shape_state(S1.schedule, 0.0), slot_angles(n), scale_floor=1e-9)
    return np.column_stack([st.pos, st.theta])


def _params(gains, composition="paper"):
    return ControllerParams(gains=gains, composition=composition)


@pytest.mark.parametrize("composition", ["paper", "soft", "position_first"])
@pytest.mark.parametrize("gains", ["fixed", "oracle", "fuzzy"])
def test_formation_on_its_slots_stays_there(composition, gains, random_rulebase):
    assert S1.schedule.profile == "step"
    assert S1.schedule.m_i == S1.schedule.m_f == 1.0
    q0 = _on_slots(21)
    log = simulate(S1, robots=21, duration=5.0, dt=DT, seed=0,
                   params=_params(gains, composition), robot=ROBOT,
                   rulebase=random_rulebase if gains == "fuzzy" else None, q0=q0)
    assert np.abs(log.wheels).max() < 1e-12  # m/s
    np.testing.assert_allclose(log.q[-1, :, :2], q0[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(log.q[-1, :, 2] - q0[:, 2]), 0.0, atol=1e-12)
    assert not log.task1_active.any()  # slots 2.4 m apart: task 1 is off


def _displaced_run(composition, displacement, duration):
    q0 = _on_slots(21)
    q0[0] += displacement
    log = simulate(S1, robots=21, duration=duration, dt=DT, seed=0,
                   params=_params("fixed", composition), robot=ROBOT, rulebase=None, q0=q0)
    return np.linalg.norm(log.q[:, :, :2] - log.q_d[:, :, :2], axis=2)


DISPLACEMENTS = [(0.4, 0.0, 0.0), (0.4, 0.3, 0.5), (-0.3, 0.2, -1.0)]


@pytest.mark.parametrize("displacement", DISPLACEMENTS)
@pytest.mark.parametrize("composition", ["paper", "soft"])
def test_displaced_robot_converges(composition, displacement):
    err = _displaced_run(composition, displacement, duration=30.0)
    assert err[0, 0] >= 0.35
    # 30 s later the robot is within 3 cm of its slot (a 12-fold reduction at least), about
    # the smallest final error of Table 1 (28.2 mm, E8). Observed: <= 1.2 cm ("paper"),
    # <= 2.6 cm ("soft"). The last centimetres are slow: near the slot the heading row fades
    # (heading_deadband) and the robot cannot move sideways.
    assert err[-1, 0] < 0.03
    assert err[-1, 0] < err[len(err) // 10, 0] or err[-1, 0] < 1e-3
    # The others stay on their slots: exactly with "paper" (task 3 is blocked). With "soft"
    # synchronisation pulls the neighbours toward the displaced robot (observed up to 6.6 cm)
    # and they are on their way back at the end (observed <= 2.9 cm).
    if composition == "paper":
        assert err[:, 1:].max() < 1e-12
    else:
        assert err[:, 1:].max() > 1e-2
        assert err[:, 1:].max() < 0.1
        assert err[-1, 1:].max() < 0.04


POSITION_FIRST_STALL = (
    "composition='position_first': N2 leaves task 3 one freedom, in-place rotation, and its "
    "rows fight over it: sigma3's orientation row (weight 2, pulling theta to theta_d, or "
    "holding theta when lambda_3 = 0) outweighs the bearing row that steers the robot to its "
    "slot, and the unconstrained pinv meets the bearing row partly with x-y motion that N2 "
    "then removes. The robot stalls with its error perpendicular to its heading "
    "(0.40 m -> 0.40 m in 30 s for a lateral offset)"
)


@pytest.mark.parametrize(
    "displacement",
    [
        (0.4, 0.0, 0.0),
        pytest.param((0.0, 0.4, 0.0),
                     marks=pytest.mark.xfail(strict=True, reason=POSITION_FIRST_STALL)),
        pytest.param((0.4, 0.3, 0.5),
                     marks=pytest.mark.xfail(strict=True, reason=POSITION_FIRST_STALL)),
    ],
)
def test_displaced_robot_converges_position_first(displacement):
    err = _displaced_run("position_first", displacement, duration=30.0)
    assert err[-1, 0] < 0.03


def test_displaced_robot_converges_with_control_step_and_integrate(ring_input):
    # The same loop as the simulator, written out: control_step + exact integration.
    q = _on_slots(21)
    q[4] += [0.25, -0.35, 0.7]
    params = _params("oracle")
    wheels = np.zeros((21, 2))
    for k in range(600):
        obstacle, _ = closest_robot(q[:, :2], sensor_range=5.0)
        shape = shape_state(S1.schedule, k * DT)
        wheels, diag = control_step(ring_input(q, obstacle=obstacle, wheels=wheels), shape,
                                    params=params, robot=ROBOT)
        assert np.all(np.abs(wheels) <= ROBOT.wheel_max_speed)
        q = integrate_unicycle(q, wheels, dt=DT, half_axle=ROBOT.half_axle)
    err = np.linalg.norm(q[:, :2] - diag.q_d[:, :2], axis=1)
    assert err[4] < 0.03
    assert np.delete(err, 4).max() < 1e-12


def _random_team_input(rng, n):
    shape = shape_state(get_scenario("S3").schedule, 23.0)
    st = slots(shape, slot_angles(n), scale_floor=1e-9)
    q = np.column_stack([st.pos + rng.normal(scale=0.8, size=(n, 2)),
                         rng.uniform(-np.pi, np.pi, n)])
    obstacle, _ = closest_robot(q[:, :2], sensor_range=5.0)
    # a few robots see an obstacle inside collision_distance, so task 1 surely acts
    ahead = np.column_stack([np.cos(q[:4, 2] + 0.3), np.sin(q[:4, 2] + 0.3)])
    obstacle[:4] = q[:4, :2] + 0.4 * ahead
    phi = slot_angles(n)
    prev, nxt = (np.arange(n) - 1) % n, (np.arange(n) + 1) % n
    inp = ControlInput(q=q, wheels=rng.uniform(-2.0, 2.0, (n, 2)), phi=phi, q_prev=q[prev],
                       phi_prev=phi[prev], prev_valid=rng.random(n) < 0.8, q_next=q[nxt],
                       phi_next=phi[nxt], next_valid=rng.random(n) < 0.8, obstacle=obstacle)
    return inp, shape


@pytest.mark.parametrize("composition", ["paper", "soft", "position_first"])
@pytest.mark.parametrize("gains", ["fixed", "oracle", "fuzzy"])
def test_single_robot_call_equals_its_row_of_the_batch(composition, gains, random_rulebase):
    rng = np.random.default_rng(700)
    n = 21
    inp, shape = _random_team_input(rng, n)
    params = _params(gains, composition)
    rb = random_rulebase if gains == "fuzzy" else None
    wheels, diag = control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb)
    assert diag.task1_active.any()  # the case exercises task 1 too
    assert np.abs(wheels).max() > 0.1
    for i in range(n):
        one = ControlInput(*(np.asarray(f)[i:i + 1] for f in inp))
        w1, d1 = control_step(one, shape, params=params, robot=ROBOT, rulebase=rb)
        np.testing.assert_allclose(w1[0], wheels[i], rtol=0, atol=1e-12)
        for name in ("q_d", "sigma2_err", "sigma3_err", "lam2", "lam3", "contrib"):
            np.testing.assert_allclose(getattr(d1, name)[0], getattr(diag, name)[i],
                                       rtol=0, atol=1e-12, err_msg=name)
        for name in ("task1_active", "saturated", "invalid"):
            assert getattr(d1, name)[0] == getattr(diag, name)[i], name


def test_fuzzy_gains_need_a_rulebase(ring_input):
    with pytest.raises(ValueError, match="rulebase"):
        control_step(ring_input(_on_slots(3)), shape_state(S1.schedule, 0.0),
                     params=_params("fuzzy"), robot=ROBOT)


def test_controller_params_validate_and_name_the_field():
    with pytest.raises(ValueError, match="composition"):
        ControllerParams(composition="bogus")
    with pytest.raises(ValueError, match="collision_activation"):
        ControllerParams(collision_distance=1.0, collision_activation=0.5)
    with pytest.raises(ValueError, match="scale_floor"):
        ControllerParams(scale_floor=0.0)
    with pytest.raises(ValueError, match="bogus"):
        ControllerParams().replace(bogus=1.0)
    with pytest.raises(ValueError, match="wheel_max_speed"):
        RobotParams(wheel_max_speed=float("nan"))
    assert ControllerParams().replace(soft_alpha=0.25).soft_alpha == 0.25


# --- the hosts' helpers: emulated sensing and the Table 1 figures ------------------------

def test_closest_robot_known_answer():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.5], [10.0, 0.0], [np.nan, 0.0]])
    obstacle, index = closest_robot(p, sensor_range=5.0)
    np.testing.assert_array_equal(index, [1, 2, 1, -1, -1])
    np.testing.assert_array_equal(obstacle[:3], p[[1, 2, 1]])
    assert np.all(np.isnan(obstacle[3:]))
    D = pairwise_distances(p)
    assert np.all(np.isinf(np.diag(D)))
    np.testing.assert_allclose(D[0, 2], np.hypot(1.0, 0.5))
    np.testing.assert_array_equal(D, D.T)
    assert np.all(np.isinf(D[4]))
    obstacle, index = closest_robot(p[:1], sensor_range=5.0)
    np.testing.assert_array_equal(index, [-1])


def test_table1_figures_known_answer():
    # Robot 0 drives 1 m along x in 10 samples and ends 3 cm from its slot; robot 1 stays.
    T = 11
    q = np.zeros((T, 2, 3))
    q[:, 0, 0] = np.linspace(0.0, 1.0, T)
    q_d = q.copy()
    q_d[-1, 0, 1] = 0.03
    wheels = np.zeros((T, 2, 2))
    wheels[:, 0] = [[0.1, 0.2]] * T
    wheels[3, 0] = [-0.5, 0.7]
    per = per_robot_table1(q, q_d, wheels)
    np.testing.assert_allclose(per["travelled_mm"], [1000.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(per["abs_error_mm"], [30.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(per["rel_error_pct"][0], 3.0)
    assert np.isnan(per["rel_error_pct"][1])  # nothing travelled
    np.testing.assert_allclose(per["vL_min_mm_s"], [-500.0, 0.0])
    np.testing.assert_allclose(per["vR_max_mm_s"], [700.0, 0.0])
    team = team_table1(per)
    assert team["travelled_mm"] == pytest.approx(500.0)
    assert team["rel_error_pct"] == pytest.approx(3.0)  # NaN robots are left out
    assert team_table1(per, robots=np.array([0]))["abs_error_mm"] == pytest.approx(30.0)
