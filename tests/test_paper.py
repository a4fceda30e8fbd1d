"""The paper readings (scenario variants) and ``swarm paper``'s pieces, on small runs."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm_agent.core import (
    PAPER_TABLE1,
    READINGS,
    SCENARIOS,
    TABLE1_KEYS,
    ControllerParams,
    RobotParams,
    Scenario,
    get_scenario,
    shape_state,
    slot_angles,
    slots,
)
from world_sim.backends import default_specs
from world_sim.engine import initial_poses, simulate
from world_sim.paper import RUNS, TABLES, RunSpec, generate, parse_markdown_tables
from world_sim.summary import summarize

SWARM = str(Path(sys.executable).with_name("swarm"))
DOCS = Path(__file__).resolve().parents[1] / "docs" / "results.md"


def _swarm(*args, timeout=300):
    return subprocess.run([SWARM, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, check=False)


def test_presets_keep_their_start_and_backends():
    # The readings are additive: every preset still starts on its slots facing theta_d.
    for name, sc in SCENARIOS.items():
        assert (sc.start_heading, sc.backend, sc.paper_row) == ("slot", "", name)
    sc = get_scenario("S2")
    q = initial_poses(sc, 21, seed=0, robot=RobotParams())
    st = slots(shape_state(sc.schedule, 0.0), slot_angles(21), scale_floor=1e-9)
    np.testing.assert_array_equal(q, np.column_stack([st.pos, st.theta]))


def test_random_start_headings_are_seeded_and_keep_the_slots():
    base = initial_poses(get_scenario("S2"), 21, seed=0, robot=RobotParams())
    a = initial_poses(get_scenario("s2-paper-start"), 21, seed=0, robot=RobotParams())
    b = initial_poses(get_scenario("S2-PAPER-START"), 21, seed=0, robot=RobotParams())
    c = initial_poses(get_scenario("S2-paper-start"), 21, seed=1, robot=RobotParams())
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:, :2], base[:, :2])
    assert not np.allclose(a[:, 2], base[:, 2])
    assert not np.allclose(a[:, 2], c[:, 2])
    assert np.all((a[:, 2] >= -np.pi) & (a[:, 2] < np.pi))


def test_aligned_headings_face_one_way():
    sc = Scenario("X", "aligned", get_scenario("S2").schedule, 5, 10.0,
                  start_heading="aligned", start_heading_angle=0.5)
    assert np.all(initial_poses(sc, 5, seed=0, robot=RobotParams())[:, 2] == 0.5)


@pytest.mark.parametrize("bad", [{"start_heading": "north"}, {"start_heading_angle": float("nan")}])
def test_scenario_rejects_bad_start_headings(bad):
    with pytest.raises(ValueError, match="start_heading"):
        Scenario("X", "x", get_scenario("S2").schedule, 3, 10.0, **bad)


def test_unknown_name_lists_the_readings():
    with pytest.raises(ValueError, match="S2-paper-start"):
        get_scenario("S2-paper-nothing")


def test_reading_backend_and_paper_row():
    assert default_specs(get_scenario("S2-paper-pioneer")) == ["pioneer"]
    assert get_scenario("S4-paper-turning").schedule.rotation_rate > 0.0
    for r in READINGS.values():
        assert r.paper_row in PAPER_TABLE1
    sc = get_scenario("S4-paper-turning")
    log = simulate(sc, robots=4, duration=0.5, dt=0.05, seed=0, params=ControllerParams(gains="fixed"),
                   robot=RobotParams(), rulebase=None)
    s = summarize(log, scenario=sc, robots=4, duration=0.5, dt=0.05, seed=0,
                  params=ControllerParams(gains="fixed"), robot=RobotParams())
    assert s["scenario"] == "S4-paper-turning"
    assert s["paper_table1"] == dict(zip(TABLE1_KEYS, PAPER_TABLE1["S4"], strict=True))


def test_parse_markdown_tables():
    text = "x\n<!-- paper:t1 -->\n\n| a | b |\n|---|---|\n| 1 | 2 |\n|  | 3 |\nafter\n"
    assert parse_markdown_tables(text) == {"t1": (["a", "b"], [["1", "2"], ["", "3"]])}
    with pytest.raises(ValueError, match="paper:t2"):
        parse_markdown_tables("<!-- paper:t2 -->\ntext only\n")


def test_docs_mark_every_table_of_the_generator():
    marked = parse_markdown_tables(DOCS.read_text())
    assert sorted(marked) == sorted(TABLES)
    keys = [r.key for r in RUNS]
    assert len(keys) == len(set(keys))


def test_generate_writes_figures_and_run_dirs(tmp_path):
    spec = RunSpec("E6-small", "E6", figures=True, duration=2.0)
    seen = []
    out = generate(tmp_path, runs=[spec], progress=lambda d, t, k, s: seen.append((d, t, k)))
    assert seen == [(1, 1, "E6-small")]
    names = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert names == [f"fig{n:02d}-E6-{f}" for n, f in zip(range(9, 14), (
        "trajectories.png", "position_errors.png", "sigma2.png", "sigma3.png", "wheels.png"),
        strict=True)]
    summary = json.loads((tmp_path / "runs" / "E6-small" / "summary.json").read_text())
    assert summary["table1"] == out["summaries"]["E6-small"]["table1"]
    assert out["tables"] == {}  # a partial run renders no table whose runs are missing


def test_cli_rejects_bad_jobs(tmp_path):
    done = _swarm("paper", "--out", tmp_path, "--jobs", "0")
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "--jobs" in done.stderr
    assert "Traceback" not in done.stderr


def test_sim_runs_a_reading(tmp_path):
    done = _swarm("sim", "S2-paper-pioneer", "--robots", 3, "--duration", 1, "--gains", "fixed",
                  "--no-figures", "--quiet", "--out", tmp_path / "r")
    assert done.returncode == 0, done.stderr
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["scenario"] == "S2-paper-pioneer"
    assert s["backends"]
    assert "pioneer" in json.dumps(s["backends"])
