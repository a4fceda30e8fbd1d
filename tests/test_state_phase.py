"""The world's real-time state publication: each robot's state at its agent's rate and phase."""

from __future__ import annotations

import pytest

from swarm_agent.core import get_scenario
from world_sim.config import WorldConfig
from world_sim.state_phase import StatePhases


def _run(phases: StatePhases, steps: range, cycle: dict[int, float],
         publish_s: float = 0.2) -> dict[int, list[int]]:
    """Drive ``phases`` as the world's loop does, with agents cycling at fixed phases.

    Robot ``i``'s agent cycles at ``m * every + cycle[i]`` steps, ``m = 0, 1, ...``. The
    world takes the commands at each step's start, then publishes the states due, which
    reach the agents ``publish_s`` steps after the step's start. Returns each robot's
    input age at each cycle, in steps: the step whose start its cycle follows less the
    tick of the newest state it holds (0 is the best there is; 1 where that step's state
    arrives after the cycle).
    """
    every = phases.every
    arrive: dict[int, list[tuple[float, int]]] = {i: [] for i in cycle}  # (time, tick)
    sent: dict[int, tuple[int, int]] = {}  # robot -> (marker, tick) of its newest command
    ages: dict[int, list[int]] = {i: [] for i in cycle}
    n = 0
    for k in steps:
        # the agents' cycles between the starts of steps k - 1 and k
        for i, c in cycle.items():
            for m in range(max(0, (k - 2) // every - 1), k // every + 2):
                t = m * every + c
                if k - 1 <= t < k:
                    held = [tick for at, tick in arrive[i] if at <= t]
                    if held:
                        n += 1
                        sent[i] = (n, held[-1])
                        ages[i].append(k - 1 - held[-1])
        phases.observe(k, dict(sent))
        due = phases.due(k)
        for i in cycle if due is None else due:
            if i in arrive:
                arrive[i].append((k + publish_s, k))
    return ages


def test_every_step_when_the_rates_match() -> None:
    p = StatePhases(3, 1)
    assert p.due(0) is None
    assert p.due(7) is None
    p.observe(5, {0: (1.0, 4)})
    assert p.phase == [0, 0, 0]
    assert p.moves == 0


def test_each_robot_is_published_once_per_period_just_before_its_cycle() -> None:
    p = StatePhases(4, 2, confirm=2)
    assert p.due(0) == [0, 1, 2, 3]  # before any command: phase 0
    assert p.due(1) == []
    # robot 0 cycles 0.5 steps after its phase-0 step, robot 1 1.5 steps after it; robot 2
    # 0.1 steps after a step start, before that step's state arrives (0.2); robot 3 has no agent
    ages = _run(p, range(2, 200), {0: 0.5, 1: 1.5, 2: 0.1})
    assert p.phase[0] == 0
    assert p.phase[1] == 1  # moved to the step just before its cycle
    assert p.phase[2] == 1  # one step earlier than the step it cycles after
    assert p.phase[3] == 0
    for i in (0, 1):  # once settled, every cycle has the state of the step it falls in
        assert set(ages[i][-50:]) == {0}
    assert set(ages[2][-50:]) == {1}  # that step's state comes too late: the one before it
    for k in range(200, 210):  # every robot exactly once per two steps
        assert sorted(p.due(k) + p.due(k + 1)) == [0, 1, 2, 3]


def test_a_phase_found_too_late_is_not_tried_again_within_forget() -> None:
    p = StatePhases(1, 2, confirm=2, forget=1000)
    ages = _run(p, range(2, 400), {0: 0.1})
    moves = p.moves
    assert moves <= 2  # learnt once, no flipping back and forth
    assert set(ages[0][-150:]) == {1}  # the state of the step before the cycle's, every cycle


def test_a_single_late_cycle_does_not_move_the_phase() -> None:
    p = StatePhases(1, 2, confirm=2)
    p.due(0)
    p.due(2)
    p.observe(3, {0: ("a", 2)})  # on time: the state of step 2 was used
    p.due(4)
    p.observe(5, {0: ("b", 2)})  # one cycle missed step 4's state (published in time)
    p.due(6)
    p.observe(7, {0: ("c", 6)})  # on time again
    assert p.phase == [0]
    assert p.moves == 0


def test_three_steps_a_period() -> None:
    p = StatePhases(2, 3, confirm=2)
    ages = _run(p, range(2, 300), {0: 2.5, 1: 1.5})
    assert p.phase == [2, 1]
    assert set(ages[0][-30:]) == {0}
    assert set(ages[1][-30:]) == {0}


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
