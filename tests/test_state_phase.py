"""The world's real-time state publication: each robot's state at its agent's rate and phase."""

from __future__ import annotations

import pytest

from swarm_agent.core import get_scenario
from world_sim.config import WorldConfig
from world_sim.state_phase import StatePhases


def _feed(phases: StatePhases, steps: range, cycle_after: dict[int, int]) -> None:
    """Feed commands as robot ``i``'s agent sends them: between steps ``j`` and ``j + 1``.

    For every ``j`` with ``j % every == cycle_after[i]``; the world sees it new at ``j + 1``.
    """
    sent = dict.fromkeys(cycle_after, 0)
    for k in steps:
        for i, r in cycle_after.items():
            if (k - 1) % phases.every == r:
                sent[i] += 1
        phases.observe(k, {i: sent[i] for i in cycle_after if sent[i]})


def test_every_step_when_the_rates_match() -> None:
    p = StatePhases(3, 1)
    assert p.due(0) is None
    assert p.due(7) is None
    p.observe(5, {0: 1.0})
    assert p.phase == [0, 0, 0]
    assert p.moves == 0


def test_each_robot_is_published_once_per_period_on_the_step_before_its_cycle() -> None:
    p = StatePhases(4, 2, confirm=2)
    assert p.due(0) == [0, 1, 2, 3]  # before any command: phase 0
    assert p.due(1) == []
    _feed(p, range(1, 20), {0: 0, 1: 1, 2: 1})  # robot 3 has no agent yet
    assert p.phase == [0, 1, 1, 0]
    assert p.moves == 2
    for k in range(20, 30):  # every robot exactly once per two steps
        assert sorted(p.due(k) + p.due(k + 1)) == [0, 1, 2, 3]


def test_a_single_late_cycle_does_not_move_the_phase() -> None:
    p = StatePhases(1, 2, confirm=2)
    _feed(p, range(1, 10), {0: 0})  # commands new at odd steps: phase 0
    assert p.phase == [0]
    assert p.moves == 0
    p.observe(10, {0: "late"})  # one command new at an even step (a jittered cycle)
    p.observe(11, {0: "late"})  # nothing new
    p.observe(13, {0: "on time"})  # new at an odd step again
    assert p.phase == [0]
    assert p.moves == 0
    p.observe(14, {0: "late 1"})
    p.observe(16, {0: "late 2"})  # two in a row: the agent's phase moved
    assert p.phase == [1]
    assert p.moves == 1


def test_three_steps_a_period() -> None:
    p = StatePhases(2, 3, confirm=2)
    _feed(p, range(1, 30), {0: 2, 1: 1})
    assert p.phase == [2, 1]
    assert [p.due(k) for k in range(3)] == [[], [1], [0]]


@pytest.mark.parametrize(("mode", "rate", "every"), [("realtime", 10.0, 2),
                                                     ("realtime", 20.0, 1),
                                                     ("realtime", 100.0, 1),
                                                     ("realtime", 5.0, 4),
                                                     ("lockstep", 10.0, 1)])
def test_state_every_follows_the_rate(mode: str, rate: float, every: int) -> None:
    c = WorldConfig(get_scenario("S2"), 4, mode=mode, dt=0.05, state_rate_hz=rate)
    assert c.state_every == every


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_state_rate_is_refused(rate: float) -> None:
    with pytest.raises(ValueError, match="state_rate_hz"):
        WorldConfig(get_scenario("S2"), 4, mode="realtime", state_rate_hz=rate)
