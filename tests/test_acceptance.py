"""Acceptance of issue 2: full-length S1-S4 runs with 21 robots, fuzzy gains (slow tier)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm_agent.core import (
    PAPER_TABLE1,
    TABLE1_KEYS,
    ControllerParams,
    RobotParams,
    get_scenario,
    per_robot_table1,
    team_table1,
)
from swarm_agent.rulebase_io import load_rulebase
from world_sim.engine import simulate

pytestmark = pytest.mark.slow


def _run(name: str) -> tuple[dict[str, float], object]:
    sc = get_scenario(name)
    log = simulate(sc, robots=21, duration=sc.duration, dt=0.05, seed=0, params=ControllerParams(),
                   robot=RobotParams(), rulebase=load_rulebase())
    return team_table1(per_robot_table1(log.q, log.q_d, log.wheels)), log


@pytest.mark.parametrize("name", ["S2", "S3", "S4"])
def test_reproduction_meets_issue_targets(name: str) -> None:
    table, log = _run(name)
    paper = dict(zip(TABLE1_KEYS, PAPER_TABLE1[name], strict=True))
    assert table["abs_error_mm"] <= paper["abs_error_mm"]
    assert int(log.saturated.sum()) == 0
    assert float(np.abs(log.wheels).max()) <= RobotParams().wheel_max_speed
    if name in ("S2", "S3"):  # no chattering: travelled within 15 % of the paper's
        assert abs(table["travelled_mm"] / paper["travelled_mm"] - 1.0) <= 0.15
    if name == "S4":
        assert not log.overlap_pairs
    if name == "S2":
        assert not log.overlap_pairs


def test_s1_meets_issue_targets() -> None:
    table, log = _run("S1")
    assert table["abs_error_mm"] <= PAPER_TABLE1["S1"][5]
    assert int(log.saturated.sum()) == 0
    assert float(np.abs(log.wheels).max()) <= RobotParams().wheel_max_speed
    assert not log.overlap_pairs


@pytest.mark.parametrize("seed", [1, 2, 3])  # seed 1: tests/test_deadlock.py as well
def test_s1_other_random_starts_converge_without_contact(seed: int) -> None:
    # The escape and the barrier are not tuned to seed 0: other starts converge as well.
    sc = get_scenario("S1")
    log = simulate(sc, robots=21, duration=sc.duration, dt=0.05, seed=seed,
                   params=ControllerParams(), robot=RobotParams(), rulebase=load_rulebase())
    table = team_table1(per_robot_table1(log.q, log.q_d, log.wheels))
    assert table["abs_error_mm"] <= PAPER_TABLE1["S1"][5]
    assert int(log.saturated.sum()) == 0
    assert not log.overlap_pairs


def test_shipped_rulebase_regenerates_to_rounding() -> None:
    swarm = Path(sys.executable).with_name("swarm")
    res = subprocess.run([str(swarm), "fuzzy", "identify", "--check"], capture_output=True, text=True,
                         timeout=900, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "matches" in res.stdout
