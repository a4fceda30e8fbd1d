"""The one world step both world loops call: sensing, contacts, start poses, the log."""

import numpy as np
import pytest

from swarm_agent.bus import schema
from swarm_agent.core import (
    ControllerParams,
    RobotParams,
    closest_robot,
    get_scenario,
    integrate_unicycle,
    pairwise_distances,
    wheels_to_twist,
    wrap_angle,
)
from swarm_agent.core.kinematics import integrate_twist
from world_sim.process import diag_columns
from world_sim.step import DENSE_MAX, START_MARGIN, ContactBook, initial_poses, sense
from world_sim.teamlog import empty_log, log_bytes

ROBOT = RobotParams()


def _dense_pairs(pos, contact):
    D = pairwise_distances(pos)
    ii, jj = np.nonzero(np.triu(contact > D, 1))
    return set(zip(ii.tolist(), jj.tolist(), strict=True)), D


def test_large_team_sensing_matches_the_dense_one():
    rng = np.random.default_rng(11)
    for n, grid in ((300, False), (500, True)):
        assert n > DENSE_MAX  # the k-d tree path
        pos = rng.uniform(-6.0, 6.0, (n, 2))
        if grid:
            pos = np.round(pos, 1)  # exact ties and coincident robots
        pairs, D = _dense_pairs(pos, 0.5)
        obstacle, _ = closest_robot(pos, sensor_range=2.0, distances=D)
        s = sense(pos, sensor_range=2.0, contact=0.5)
        np.testing.assert_array_equal(s.obstacle, obstacle)
        assert s.min_separation == D.min()
        assert {(int(c) // n, int(c) % n) for c in s.contacts} == pairs
        assert np.all(np.diff(s.contacts) > 0)  # sorted and unique, as ContactBook needs


def test_large_team_sensing_breaks_many_way_ties_to_the_lowest_index():
    # A square lattice: four neighbours at exactly 1 m; five robots on one spot.
    g = np.arange(20.0)
    pos = np.column_stack([np.repeat(g, 20), np.tile(g, 20)])
    # And a robot with twelve neighbours at exactly 5 m (integer points of a circle).
    ring = [(5, 0), (-5, 0), (0, 5), (0, -5), (3, 4), (3, -4), (-3, 4), (-3, -4), (4, 3),
            (4, -3), (-4, 3), (-4, -3)]
    star = np.array([(100.0, 100.0)] + [(100.0 + x, 100.0 + y) for x, y in ring])
    pos = np.concatenate([pos, np.full((5, 2), 7.0), star])[::-1].copy()  # shuffle indices
    n = len(pos)
    assert n > DENSE_MAX
    D = pairwise_distances(pos)
    obstacle, _ = closest_robot(pos, sensor_range=6.0, distances=D)
    s = sense(pos, sensor_range=6.0, contact=0.5)
    np.testing.assert_array_equal(s.obstacle, obstacle)
    assert s.min_separation == 0.0
    assert {(int(c) // n, int(c) % n) for c in s.contacts} == _dense_pairs(pos, 0.5)[0]


def test_small_team_sensing_codes_pairs_sorted():
    rng = np.random.default_rng(12)
    pos = np.round(rng.uniform(-2.0, 2.0, (40, 2)), 1)
    pairs, D = _dense_pairs(pos, 0.5)
    s = sense(pos, sensor_range=2.0, contact=0.5)
    assert pairs
    assert {(int(c) // 40, int(c) % 40) for c in s.contacts} == pairs
    assert np.all(np.diff(s.contacts) > 0)
    assert s.min_separation == D.min()
    one = sense(pos[:1], sensor_range=2.0, contact=0.5)
    assert one.min_separation == np.inf
    assert one.contacts.size == 0
    assert np.isnan(one.obstacle).all()


def test_contact_book_reports_each_contact_when_it_starts():
    book = ContactBook(10)
    code = lambda *ps: np.array(sorted(i * 10 + j for i, j in ps), dtype=np.int64)  # noqa: E731
    assert book.new_pairs(code((0, 1), (2, 3))) == [(0, 1), (2, 3)]
    assert book.new_pairs(code((0, 1), (2, 3))) == []  # still in contact: nothing new
    assert book.new_pairs(code((0, 1), (4, 9))) == [(4, 9)]
    assert book.new_pairs(code()) == []
    assert book.new_pairs(code((0, 1))) == [(0, 1)]  # a new contact of an old pair


def test_engine_books_every_pair_that_touched():
    from world_sim.engine import simulate

    # 300 robots on the paper's S2 ellipse: slots 0.19 m apart, neighbours touch.
    sc, n = get_scenario("S2"), 300
    log = simulate(sc, robots=n, duration=0.15, dt=0.05, seed=0, params=ControllerParams(gains="fixed"),
                   robot=ROBOT, rulebase=None)
    want = set()
    for q in log.q:
        want |= _dense_pairs(q[:, :2], 2.0 * ROBOT.radius)[0]
    assert want
    assert log.overlap_pairs == want


def _plain_random_starts(scenario, n, seed):
    """The placement loop as it was written before the grid: the oracle."""
    rng = np.random.default_rng(seed)
    gap = 2.0 * ROBOT.radius + START_MARGIN
    half = scenario.random_half_width
    pos = []
    for _ in range(100000):
        p = rng.uniform(-half, half, size=2)
        if all(np.hypot(*(p - o)) >= gap for o in pos):
            pos.append(p)
            if len(pos) == n:
                break
    theta = rng.uniform(-np.pi, np.pi, size=n)
    return np.concatenate([np.array(pos), theta[:, None]], axis=1)


@pytest.mark.parametrize(("name", "n", "seed"), [("S1", 21, 0), ("S1", 21, 7), ("E5", 3, 1),
                                                 ("S1", 400, 3)])
def test_random_starts_are_those_of_the_plain_loop(name, n, seed):
    sc = get_scenario(name)
    got = initial_poses(sc, n, seed=seed, robot=ROBOT)
    np.testing.assert_array_equal(got, _plain_random_starts(sc, n, seed))


def test_random_starts_of_a_crowded_square_keep_the_gap():
    from dataclasses import replace

    sc = replace(get_scenario("S1"), random_half_width=6.0)  # 100 robots: rejections happen
    q = initial_poses(sc, 100, seed=5, robot=ROBOT)
    np.testing.assert_array_equal(q, _plain_random_starts(sc, 100, 5))
    assert pairwise_distances(q[:, :2]).min() >= 2.0 * ROBOT.radius + START_MARGIN
    with pytest.raises(ValueError, match="cannot place"):
        initial_poses(replace(sc, random_half_width=1.0), 50, seed=0, robot=ROBOT)


def test_integrate_twist_is_the_arc_pioneer_and_ideal_integrated_before():
    rng = np.random.default_rng(3)
    q = rng.uniform(-5.0, 5.0, (50, 3))
    w = rng.uniform(-2.2, 2.2, (50, 2))
    w[:5, 1] = w[:5, 0]  # straight lines, omega = 0
    v, om = wheels_to_twist(w[:, 0], w[:, 1], half_axle=ROBOT.half_axle)
    dt = 0.05
    # The text of pioneer.unicycle_arc (and of integrate_unicycle) before they became one.
    half = 0.5 * om * dt
    chord = v * dt * np.sinc(half / np.pi)
    mid = q[:, 2] + half
    old = np.column_stack([q[:, 0] + chord * np.cos(mid), q[:, 1] + chord * np.sin(mid),
                           wrap_angle(q[:, 2] + om * dt)])
    np.testing.assert_array_equal(integrate_twist(q, v, om, dt=dt), old)  # bit for bit
    np.testing.assert_array_equal(integrate_unicycle(q, w, dt=dt, half_axle=ROBOT.half_axle), old)


def test_diag_columns_put_nan_and_the_slot_where_a_robot_sent_nothing():
    g = schema.CmdDiag(q_d=(1.0, 2.0, 3.0), sigma2_err=(0.1, 0.2, 0.3), sigma3_err=(0.4, 0.5, 0.6),
                       lam2=(1.0, 1.0, 1.0), lam3=(0.5, 0.5, 0.5), contrib=(0.0, 0.1, 0.2),
                       task1_active=True, saturated=True, invalid=False, raw_peak=1.5,
                       gain_bounded=True)
    slots = np.arange(9.0).reshape(3, 3)
    d = diag_columns([None, g, None], slots)
    np.testing.assert_array_equal(d.q_d, [[0.0, 1.0, 2.0], [1.0, 2.0, 3.0], [6.0, 7.0, 8.0]])
    np.testing.assert_array_equal(d.sigma3_err[1], g.sigma3_err)
    assert np.isnan(d.lam2[[0, 2]]).all()
    assert np.isnan(d.raw_peak[0])
    assert d.raw_peak[1] == 1.5
    assert d.task1_active.tolist() == d.saturated.tolist() == d.gain_bounded.tolist() \
        == [False, True, False]
    every = diag_columns([g, g], None)  # nobody missing: no slots needed
    assert every.lam3.shape == (2, 3)
    assert every.gain_bounded.all()


def test_log_bytes_is_what_empty_log_allocates():
    for reported, teacher in ((False, False), (True, False), (True, True)):
        log = empty_log(7, 5, 0.05, reported=reported, teacher=teacher)
        arrays = [v for v in vars(log).values() if isinstance(v, np.ndarray)]
        assert sum(a.nbytes for a in arrays) == log_bytes(7, 5, reported=reported,
                                                          teacher=teacher)
