"""Deadlock resolution (core/deadlock.py, issue 28): the term itself, then S1's frozen seeds.

The unit tests pin what the term does on the smallest cases of the three frozen forms
(exact cancellation, obstacle ahead, obstacle abeam), on both back-ends, and that it leaves
the command alone, bit for bit, where it must. The slow tests run the twelve seeds of
issue 28 (S1, 21 robots, 120 s) that ended above 50 mm before it, on numpy and on numba.
"""

import math
import os

import numpy as np
import pytest

from swarm_agent.core import RobotParams, get_scenario, per_robot_table1, team_table1
from swarm_agent.core.deadlock import COMMIT_TURN, ESCAPE, FAR, NEAR, approach_floor, resolve
from swarm_agent.core.kernel import SCALAR, VECTOR, realisable
from swarm_agent.core.params import controller_preset
from swarm_agent.rulebase_io import load_rulebase

ROBOT = RobotParams()
HL = ROBOT.half_axle
MARGIN = 0.9 * ROBOT.wheel_max_speed
FAR_AWAY = (5.0, 0.0)  # a world error well beyond NEAR: the term at full strength


def _resolve(phi_dot, *, obstacle, h=1.0, theta=0.0, error=FAR_AWAY, gain=2.0, axis=True,
             wheels=(0.0, 0.0), commit=True):
    """``resolve`` on floats and on one-robot numpy columns; both results, checked equal."""
    d = math.hypot(*obstacle)
    frame = (math.cos(theta), math.sin(theta), HL)
    one = resolve(SCALAR, phi_dot=phi_dot, to_obstacle=obstacle, dist_safe=d or 1.0, h=h,
                  error=(*error, 0, 0, 0, 0, 0), frame=frame, axis=axis, gain=gain,
                  margin=MARGIN, wheels=wheels, commit=commit)
    col = [np.array([x]) for x in phi_dot]
    team = resolve(VECTOR, phi_dot=tuple(col), to_obstacle=tuple(np.array([x]) for x in obstacle),
                   dist_safe=np.array([d or 1.0]), h=np.array([h]),
                   error=tuple(np.array([x]) for x in (*error, 0, 0, 0, 0, 0)),
                   frame=(np.cos(np.array([theta])), np.sin(np.array([theta])), HL), axis=axis,
                   gain=gain, margin=MARGIN, wheels=tuple(np.array([w]) for w in wheels),
                   commit=commit)
    team_f = tuple(float(np.asarray(x).ravel()[0]) for x in team)
    np.testing.assert_allclose(team_f, one, rtol=1e-13, atol=1e-15)
    return one


def _twist(w):
    """``(v, theta_dot)`` of wheel speeds in the paper's convention (eq. 1)."""
    return 0.5 * (w[0] + w[1]), (w[0] - w[1]) / (2.0 * HL)


def test_nothing_changes_where_task1_is_off_or_the_robot_is_at_its_slot():
    pd = (0.7, 0.3, 0.9)
    assert _resolve(pd, obstacle=(0.6, 0.0), h=0.0) == pd  # the same objects, not just close
    assert _resolve(pd, obstacle=(0.6, 0.0), h=float("nan")) == pd
    assert _resolve(pd, obstacle=(0.6, 0.0), error=(NEAR, 0.0)) == pd  # within NEAR: left alone
    assert _resolve(pd, obstacle=(0.6, 0.0), gain=0.0, h=1.0)[2] == pd[2]


def test_exact_cancellation_turns_toward_the_dropped_lateral_part():
    # Form A: the wheels cancel (v = 0, no turn) while eq. (8) asks for 1 m/s to the left
    # (obstacle on the right, so no part of it closes in: nothing is added forward)
    v, om = _twist(_resolve((0.0, 0.0, 1.0), obstacle=(0.0, -0.56), axis=False))
    assert om > 0.5  # turns left (counter-clockwise), to drive forward along it
    assert abs(v) < 1e-12
    # an axis robot may back along it instead: exactly sideways, both branches are as far,
    # and it takes the one the composed command already turns toward
    _, om_l = _twist(_resolve((0.01, -0.01, 1.0), obstacle=(0.0, -0.56)))
    _, om_r = _twist(_resolve((-0.01, 0.01, 1.0), obstacle=(0.0, -0.56)))
    assert om_l > 0.5
    assert om_r < -0.5


def test_obstacle_ahead_turns_right_and_adds_a_tangent_speed():
    # Form B2: facing the obstacle, the composition drives straight at it
    v, om = _twist(_resolve((1.0, 1.0, 0.0), obstacle=(0.55, 0.0)))
    assert om < -0.5  # the roundabout rule: right (clockwise) when head on, forward branch
    assert v == pytest.approx(1.0)  # heading at the obstacle, t . e = 0: no forward change
    # once turned a right angle, the blocked part drives it along the tangent
    v2, _ = _twist(_resolve((0.0, 0.0, 1.0), obstacle=(0.55, 0.0), theta=-0.5 * math.pi))
    assert v2 == pytest.approx(ESCAPE, rel=1e-12)


def test_the_side_follows_the_composed_velocity():
    # Form B1: obstacle abeam on the left, the composition wants forward-left into it
    _, om_left = _twist(_resolve((0.5, 0.5, 1.0), obstacle=(0.0, 0.52)))
    # the closing part turns into the tangent on u's side (forward): the turn is smaller
    # than toward u itself, and the forward speed grows
    _, om_free = _twist(_resolve((0.5, 0.5, 1.0), obstacle=(0.0, -5.0), h=1.0))
    assert om_left < om_free


def test_the_wheel_peak_never_grows_past_the_margin():
    rng = np.random.default_rng(28)
    for _ in range(500):
        pd = tuple(rng.uniform(-2.0, 2.0, 3))
        pd = (float(np.clip(pd[0], -MARGIN, MARGIN)), float(np.clip(pd[1], -MARGIN, MARGIN)), pd[2])
        ob = tuple(rng.uniform(-1.0, 1.0, 2))
        out = _resolve(pd, obstacle=ob, h=float(rng.uniform(0.0, 1.0)),
                       theta=float(rng.uniform(-math.pi, math.pi)), gain=float(rng.uniform(0, 5)))
        assert max(abs(out[0]), abs(out[1])) <= max(MARGIN, abs(pd[0]), abs(pd[1])) * (1 + 1e-12)


def test_approach_floor_only_far_from_the_slot():
    lam = (0.05, 0.07, 0.05)
    for xp in (SCALAR, VECTOR):
        near = approach_floor(xp, lam2=lam, error=(FAR, 0.0), floor=0.3)
        assert near == lam
        far = approach_floor(xp, lam2=lam, error=(2.0 * FAR, 0.0), floor=0.3)
        assert [float(x) for x in far] == [0.3, 0.3, 0.3]
        high = approach_floor(xp, lam2=(1.5, 1.5, 1.5), error=(9.0, 0.0), floor=0.3)
        assert [float(x) for x in high] == [1.5, 1.5, 1.5]


def test_the_paper_preset_turns_both_off():
    paper = controller_preset("paper")
    assert paper.deadlock_turn == 0.0
    assert paper.approach_gain == 0.0
    with pytest.raises(ValueError, match="deadlock_turn"):
        controller_preset("default", deadlock_turn=-1.0)
    with pytest.raises(ValueError, match="approach_gain"):
        controller_preset("default", approach_gain=5.0)  # above tracking_gain_max


def test_the_committed_branch_follows_the_current_turn():
    # head on (h = 1): the turned direction is exactly lateral, gamma = +-pi/2, and of the two
    # branches the composed turn picks one; a robot already turning the other way (its wheels,
    # |v_L - v_R| above COMMIT_TURN) keeps turning that way with deadlock_commit
    composed = (0.3, 0.1, 0.0)  # v_L > v_R: a turn of one sign
    free = _twist(_resolve(composed, obstacle=(0.6, 0.0), commit=False))[1]
    same = _twist(_resolve(composed, obstacle=(0.6, 0.0), wheels=(0.5, 0.0)))[1]
    other = _twist(_resolve(composed, obstacle=(0.6, 0.0), wheels=(0.0, 0.5)))[1]
    still = _twist(_resolve(composed, obstacle=(0.6, 0.0),
                            wheels=(0.5 * COMMIT_TURN, 0.0)))[1]
    assert free > 0.0
    assert same == free
    assert still == free
    assert other < 0.0


def test_the_reach_bound_caps_the_forward_speed_near_the_closest_robot():
    # an obstacle abeam (the barrier does not bind), 0.55 m away: |v| <= (0.55 - 0.52) / 2T
    params = controller_preset("default")
    contact = 2.0 * ROBOT.radius + params.barrier_margin

    def v_of(d: float, v: float, reach: float) -> float:
        wl, wr = realisable(SCALAR, phi_dot=(v + 0.1, v - 0.1, 0.0), q=(0.0, 0.0, 0.0),
                            to_obstacle=(0.0, d), dist=d, dist_safe=d, present=True, h=0.0,
                            frame=(1.0, 0.0, HL), params=params.replace(reach_period=reach),
                            robot=ROBOT)
        assert wl - wr == pytest.approx(0.2)  # the turn is kept
        return 0.5 * (wl + wr)

    T = params.reach_period
    assert v_of(0.55, 2.0, T) == pytest.approx((0.55 - contact) / (2 * T))
    assert v_of(0.55, -2.0, T) == pytest.approx(-(0.55 - contact) / (2 * T))
    assert v_of(0.52, 2.0, T) == pytest.approx(params.barrier_margin / (2 * T))  # the floor
    assert v_of(2.0, 2.0, T) == pytest.approx(2.0)  # far: free
    assert v_of(0.55, 2.0, 0.0) == pytest.approx(2.0)  # off


#: S1 seeds that ended above 50 mm before issue 28 (docs/sweeps.md, 2026-12-17), and the two
#: that still failed at 9789dce (1: a spin in place that reversed every few steps, fixed by
#: ``deadlock_commit``; 81: one robot 5.1 m from its slot, task 1 active, fixed likewise),
#: and 53 (collided in a trial without ``reach_period``).
FROZEN_SEEDS = (1, 12, 33, 34, 35, 37, 47, 53, 54, 56, 60, 70, 77, 81)


def _s1(seed: int, jit: bool, monkeypatch: pytest.MonkeyPatch):
    from world_sim.engine import simulate

    monkeypatch.setenv("SWARM_JIT", "1" if jit else "0")
    sc = get_scenario("S1")
    log = simulate(sc, robots=21, duration=sc.duration, dt=0.05, seed=seed,
                   params=controller_preset("default"), robot=ROBOT, rulebase=load_rulebase())
    per = per_robot_table1(log.q, log.q_d, log.wheels)
    return team_table1(per), per, log


@pytest.mark.slow
@pytest.mark.parametrize("jit", [False, True], ids=["numpy", "jit"])
@pytest.mark.parametrize("seed", FROZEN_SEEDS)
def test_s1_seeds_that_froze_now_converge(seed: int, jit: bool,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    if jit:
        pytest.importorskip("numba")
    table, per, log = _s1(seed, jit, monkeypatch)
    assert table["abs_error_mm"] < 10.0
    assert float(np.max(per["abs_error_mm"])) < 50.0  # every robot, not just the mean
    assert int(np.asarray(log.saturated).sum()) == 0
    assert not log.overlap_pairs
    assert float(np.min(log.min_separation)) >= 0.5
    assert os.environ["SWARM_JIT"] == ("1" if jit else "0")


@pytest.mark.slow
@pytest.mark.parametrize("jit", [False, True], ids=["numpy", "jit"])
def test_s1_at_50_robots_seed_77_keeps_its_distance(jit: bool,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    # At 9789dce robot 1 escaped its closest robot at 2 m/s into its second closest, 25, whom
    # it did not sense (0.485 m); reach_period bounds the forward speed near the closest robot
    # so that no pair closes past the contact distance in one control period.
    if jit:
        pytest.importorskip("numba")
    from swarm_agent.cli.sim_settings import _scaled
    from world_sim.engine import initial_poses, simulate

    monkeypatch.setenv("SWARM_JIT", "1" if jit else "0")
    sc, _ = _scaled(get_scenario("S1"), 50, "auto", ROBOT)
    log = simulate(sc, robots=50, duration=sc.duration, dt=0.05, seed=77,
                   params=controller_preset("default"), robot=ROBOT, rulebase=load_rulebase(),
                   q0=initial_poses(sc, 50, seed=77, robot=ROBOT))
    per = per_robot_table1(log.q, log.q_d, log.wheels)
    assert team_table1(per)["abs_error_mm"] < 10.0
    assert float(np.max(per["abs_error_mm"])) < 50.0
    assert int(np.asarray(log.saturated).sum()) == 0
    assert not log.overlap_pairs
    assert float(np.min(log.min_separation)) >= 0.5
