"""Presets at any team size: the shape grows with the team, the paper's presets stay."""

import math

import numpy as np
import pytest

from swarm_agent.core import SCENARIOS, get_scenario, min_slot_spacing, shape_state, slots
from swarm_agent.core.scaling import (
    LARGE_TEAMS,
    SLOT_MARGIN,
    large_team,
    scale_scenario,
    slot_clearance,
    team_scale,
)
from swarm_agent.core.shapes import slot_angles

R = 0.25  # footprint radius, m


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_the_paper_presets_at_their_team_size_are_untouched(name):
    sc = get_scenario(name)
    assert team_scale(sc, sc.robots, radius=R) == 1.0
    assert scale_scenario(sc, 1.0) is sc


@pytest.mark.parametrize(("name", "n"), [("S1", 1000), ("S2", 1000), ("S2", 10000),
                                         ("S4", 500), ("S3", 22), ("S3", 18), ("E6", 30)])
def test_a_grown_team_keeps_the_paper_spacing_and_at_least_the_margin(name, n):
    sc = get_scenario(name)
    f = team_scale(sc, n, radius=R)
    assert f > 1.0
    want = max(slot_clearance(sc.schedule, sc.robots), 2 * R + SLOT_MARGIN)
    big = scale_scenario(sc, f)
    assert slot_clearance(big.schedule, n) == pytest.approx(want, rel=1e-9)
    assert big.random_half_width == pytest.approx(sc.random_half_width * f, rel=1e-12)


def test_small_teams_do_not_shrink_and_spacing_sets_the_gap():
    assert team_scale(get_scenario("S1"), 10, radius=R) == 1.0
    sc = get_scenario("S2")
    f = team_scale(sc, 21, radius=R, spacing=5.0)  # explicit: applies at the paper's size too
    assert slot_clearance(scale_scenario(sc, f).schedule, 21) == pytest.approx(5.0, rel=1e-9)
    with pytest.raises(ValueError, match="spacing"):
        team_scale(sc, 100, radius=R, spacing=-1.0)
    with pytest.raises(ValueError, match="a_i"):
        scale_scenario(sc, 1e7)  # beyond ShapeSchedule's bounds (1e7 m)


def test_clearance_is_the_smallest_neighbour_distance_over_the_run():
    for name in ("S2", "S3", "S4", "E8"):
        sc = get_scenario(name)
        for n in (5, 21, 200):
            dense = min(min_slot_spacing(shape_state(sc.schedule, t), n)
                        for t in np.linspace(0.0, 900.0, 181))
            # 21 samples of the blend fraction against 181 times: within a part in 10^3
            assert slot_clearance(sc.schedule, n) == pytest.approx(dense, rel=1e-3)
    assert slot_clearance(get_scenario("S2").schedule, 1) == math.inf


def test_a_grown_shape_moves_its_slots_at_the_paper_speeds():
    sc = get_scenario("S2")
    f = 37.0
    big = scale_scenario(sc, f)
    phi = slot_angles(50)
    for t in (0.0, 10.0, 60.0, 200.0):
        small = slots(shape_state(sc.schedule, t), phi, scale_floor=1e-9)
        grown = slots(shape_state(big.schedule, f * t), phi, scale_floor=1e-9)
        np.testing.assert_allclose(grown.pos, f * small.pos, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(grown.vel, small.vel, rtol=1e-9, atol=1e-12)


def test_large_team_names():
    for name, (preset, n) in LARGE_TEAMS.items():
        sc, robots = large_team(name.lower())
        assert sc is get_scenario(preset)
        assert robots == n
    assert large_team("S2") is None


def test_a_million_robot_team_scales_within_the_shape_bounds():
    """S2-1M: S2 grown for 1,000,000 robots is a valid schedule (bounds 1e7 m and s).

    Its neighbouring slots keep the paper's spacing.
    """
    sc, n = large_team("S2-1M")
    f = team_scale(sc, n, radius=R)
    big = scale_scenario(sc, f)
    assert f > 1e4
    assert big.schedule.tau <= 1e7
    paper = slot_clearance(sc.schedule, sc.robots)
    assert slot_clearance(big.schedule, n) >= min(paper, 2 * R + SLOT_MARGIN) * (1 - 1e-9)
