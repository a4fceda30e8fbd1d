"""Run directories: summary content, CSV logs that reproduce it, atomic summary writes."""

import json
import math

import numpy as np
import pytest

from swarm_agent.core import (
    PAPER_TABLE1,
    TABLE1_KEYS,
    ControllerParams,
    RobotParams,
    get_scenario,
    min_slot_spacing,
    per_robot_table1,
    shape_state,
)
from world_sim import figures, rundir
from world_sim.engine import simulate
from world_sim.figures import _envelope
from world_sim.rundir import LOG_COLUMNS, read_run_dir, stack_columns, write_run_dir
from world_sim.summary import paper_comparison, summarize

PARAMS = ControllerParams(gains="fixed")
ROBOT = RobotParams()


def _run(name="S2", robots=4, duration=4.0, dt=0.05):
    sc = get_scenario(name)
    log = simulate(sc, robots=robots, duration=duration, dt=dt, seed=0, params=PARAMS,
                   robot=ROBOT, rulebase=None)
    summary = summarize(log, scenario=sc, robots=robots, duration=duration, dt=dt, seed=0,
                        params=PARAMS, robot=ROBOT, code_version="test")
    return sc, log, summary


@pytest.fixture(scope="module")
def s2_run():
    return _run()


def _strict_json(text):
    """Parse JSON, rejecting NaN and Infinity (not JSON, and not readable elsewhere)."""
    def bad(token):
        raise ValueError(f"non-standard JSON constant {token}")

    return json.loads(text, parse_constant=bad)


def test_summary_keys_and_values(s2_run):
    _, log, s = s2_run
    assert set(s["table1"]) == set(TABLE1_KEYS)
    assert all(len(s["per_robot"][k]) == 4 for k in TABLE1_KEYS)
    for k in TABLE1_KEYS:
        assert s["table1"][k] == pytest.approx(np.mean(s["per_robot"][k]), rel=1e-12)
    assert s["scenario"] == "S2"
    assert (s["robots"], s["duration_s"], s["dt_s"], s["seed"]) == (4, 4.0, 0.05, 0)
    assert s["samples"] == log.t.size == 81
    assert s["saturation_events"] == int(log.saturated.sum())
    assert isinstance(s["saturation_events"], int)
    assert s["min_separation_m"] == pytest.approx(float(log.min_separation.min()))
    assert s["collisions"] == 0
    assert s["collision_pairs"] == []
    assert set(s["task_activity"]) == {"task1", "task2", "task3"}
    assert all(0.0 <= v <= 1.0 for v in s["task_activity"].values())
    assert s["params"]["controller"]["gains"] == "fixed"
    assert s["params"]["robot"]["wheel_max_speed"] == ROBOT.wheel_max_speed
    assert s["paper_table1"] == dict(zip(TABLE1_KEYS, PAPER_TABLE1["S2"], strict=True))
    assert s["code_version"] == "test"
    assert "table1_hardware" not in s  # S2 has no hardware robots
    _strict_json(json.dumps(s))


def test_min_slot_spacing_is_min_over_the_run(s2_run):
    sc, _, s = s2_run
    ends = [min_slot_spacing(shape_state(sc.schedule, t), 4) for t in (0.0, 4.0)]
    assert s["min_slot_spacing_m"] <= min(ends) + 1e-12
    assert s["min_slot_spacing_m"] > 0.0


def test_task_activity_counts_contributions(s2_run):
    _, log, s = s2_run
    expected = float(np.mean(log.contrib[..., 2] > 1e-9))
    assert s["task_activity"]["task3"] == pytest.approx(expected)
    assert s["task_activity"]["task1"] == pytest.approx(float(np.mean(log.task1_active)))


def test_collisions_count_distinct_pairs(s2_run):
    sc, log, _ = s2_run
    log.overlap_pairs = {(1, 2), (0, 3)}
    try:
        s = summarize(log, scenario=sc, robots=4, duration=4.0, dt=0.05, seed=0,
                      params=PARAMS, robot=ROBOT)
    finally:
        log.overlap_pairs = set()
    assert s["collisions"] == 2
    assert s["collision_pairs"] == [[0, 3], [1, 2]]
    assert s["code_version"] == "unknown"


def test_hardware_rows_average_the_real_robots():
    _, _, s = _run("E2", robots=5, duration=2.0)
    assert s["hardware_robots"] == [0, 1, 2]
    for k in TABLE1_KEYS:
        assert s["table1_hardware"][k] == pytest.approx(np.mean(s["per_robot"][k][:3]))
    cmp = paper_comparison(s)
    assert cmp["label"] == "hardware robots"
    assert cmp["run"] == s["table1_hardware"]


def test_paper_comparison_differences(s2_run):
    _, _, s = s2_run
    cmp = paper_comparison(s)
    paper = dict(zip(TABLE1_KEYS, PAPER_TABLE1["S2"], strict=True))
    for k in TABLE1_KEYS:
        assert cmp["diff"][k] == pytest.approx(s["table1"][k] - paper[k])
    assert set(cmp["diff_pct"]) == {"travelled_mm", "abs_error_mm"}
    assert cmp["diff_pct"]["travelled_mm"] == pytest.approx(
        100.0 * (s["table1"]["travelled_mm"] - 1986.0) / 1986.0)


def test_summary_rejects_mismatched_log_and_clashing_extra(s2_run):
    sc, log, _ = s2_run
    with pytest.raises(ValueError, match="expected 5"):
        summarize(log, scenario=sc, robots=5, duration=4.0, dt=0.05, seed=0, params=PARAMS,
                  robot=ROBOT)
    with pytest.raises(ValueError, match="table1"):
        summarize(log, scenario=sc, robots=4, duration=4.0, dt=0.05, seed=0, params=PARAMS,
                  robot=ROBOT, extra={"table1": {}})


def test_single_robot_summary_is_strict_json(tmp_path):
    _, _, s = _run("S2", robots=1, duration=1.0)
    assert s["min_separation_m"] is None  # infinite: no other robot
    assert s["min_slot_spacing_m"] is None
    _strict_json(json.dumps(s))


def test_logs_round_trip_and_reproduce_table1(tmp_path, s2_run):
    _, log, s = s2_run
    out = write_run_dir(tmp_path / "run", log, s, figures=False, gif=False)
    assert sorted(p.name for p in out.iterdir()) == [
        "robot_00.csv", "robot_01.csv", "robot_02.csv", "robot_03.csv", "summary.json"]
    summary, logs = read_run_dir(out)
    assert summary == _strict_json(json.dumps(s))
    assert len(logs) == 4
    assert all(tuple(r) == LOG_COLUMNS for r in logs)
    q = stack_columns(logs, ("x", "y", "theta"))
    q_d = stack_columns(logs, ("x_d", "y_d", "theta_d"))
    wheels = stack_columns(logs, ("vL", "vR"))
    # The logs keep 10 significant digits: 1e-8 m at 10 m.
    np.testing.assert_allclose(q, log.q, rtol=0, atol=1e-8)
    np.testing.assert_allclose(wheels, log.wheels, rtol=0, atol=1e-9)
    np.testing.assert_allclose(logs[0]["t"], log.t, atol=1e-12)
    np.testing.assert_array_equal(logs[2]["saturated"], log.saturated[:, 2])
    np.testing.assert_array_equal(logs[1]["task3"], log.contrib[:, 1, 2] > 1e-9)
    np.testing.assert_allclose(stack_columns(logs, ("s2x", "s2y", "s2th")), log.sigma2_err,
                               atol=1e-9)
    np.testing.assert_allclose(stack_columns(logs, ("l3x", "l3y", "l3th")), log.lam3, atol=1e-9)
    again = per_robot_table1(q, q_d, wheels)
    for k in TABLE1_KEYS:
        # Table 1 prints 0.1 mm; the recomputation agrees to far better than that.
        np.testing.assert_allclose(again[k], summary["per_robot"][k], rtol=1e-6, atol=1e-4)


def test_rewrite_removes_stale_logs(tmp_path, s2_run):
    _, log, s = s2_run
    out = tmp_path / "run"
    out.mkdir()
    (out / "robot_07.csv").write_text("stale\n")
    (out / "notes.txt").write_text("kept\n")
    write_run_dir(out, log, s, figures=False, gif=False)
    assert not (out / "robot_07.csv").exists()
    assert (out / "notes.txt").exists()


def test_failed_write_leaves_no_summary(tmp_path, s2_run, monkeypatch):
    _, log, s = s2_run
    out = write_run_dir(tmp_path / "run", log, s, figures=False, gif=False)
    assert (out / "summary.json").exists()

    def broken(*args, **kwargs):
        raise RuntimeError("disk full while drawing")

    monkeypatch.setattr(figures, "write_figures", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_run_dir(out, log, s, figures=True, gif=False)
    # The old summary described the old logs: it is gone, and no temporary file is left.
    assert not (out / "summary.json").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    with pytest.raises(ValueError, match=r"no summary\.json"):
        read_run_dir(out)


def test_summary_write_failure_leaves_no_temporary(tmp_path, s2_run, monkeypatch):
    _, log, s = s2_run

    def broken_replace(src, dst):
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(rundir.os, "replace", broken_replace)
    with pytest.raises(OSError, match="simulated crash"):
        write_run_dir(tmp_path / "run", log, s, figures=False, gif=False)
    assert not (tmp_path / "run" / "summary.json").exists()
    assert not [p for p in (tmp_path / "run").iterdir() if p.name.startswith(".")]


def test_non_finite_summary_is_refused(tmp_path, s2_run):
    _, log, s = s2_run
    with pytest.raises(ValueError, match="JSON"):
        write_run_dir(tmp_path / "run", log, {**s, "bad": math.nan}, figures=False, gif=False)


def test_read_run_dir_rejects_bad_logs(tmp_path, s2_run):
    _, log, s = s2_run
    out = write_run_dir(tmp_path / "run", log, s, figures=False, gif=False)
    (out / "robot_02.csv").write_text("t,x\n0,1\n")
    with pytest.raises(ValueError, match=r"robot_02\.csv"):
        read_run_dir(out)
    (out / "summary.json").write_text("{not json")
    with pytest.raises(ValueError, match="cannot read"):
        read_run_dir(out)


def test_code_version_names_the_package():
    assert rundir.code_version().startswith("nsb-swarm ")


def test_envelope_keeps_extremes_in_order():
    rng = np.random.default_rng(20240601)
    t = np.arange(6001) * 0.05
    y = rng.normal(size=(6001, 3))
    tt, yy = _envelope(t, y, buckets=500)
    assert tt.shape == yy.shape
    assert tt.shape[0] < 1100
    np.testing.assert_array_equal(yy.max(axis=0), y.max(axis=0))
    np.testing.assert_array_equal(yy.min(axis=0), y.min(axis=0))
    assert np.all(np.diff(tt, axis=0) > 0.0)
    assert np.all(tt[-1] == t[-1])
    _, short_y = _envelope(t[:50], y[:50], buckets=500)
    np.testing.assert_array_equal(short_y, y[:50])


def test_summary_text_is_json_dumps_indented():
    """The fast writer gives json.dumps(indent=1)'s text, long lists of numbers included."""
    rng = np.random.default_rng(3)
    col = rng.normal(size=200).tolist()
    col[5], col[7] = None, 12  # None and ints as summarize writes them
    doc = {"per_robot": {"a": col, "b": [1.5e-300, -0.0] * 40, "short": [1.0, 2.0]},
           "nested": [[3.0] * 70, [True] * 70, [], ["x"] * 80], "flag": True, "n": None,
           "deep": {"deeper": {"col": list(range(100))}}}
    assert rundir.summary_text(doc) == json.dumps(doc, indent=1, allow_nan=False) + "\n"
    assert json.loads(rundir.summary_text(doc)) == doc
    with pytest.raises(ValueError, match="JSON compliant"):
        rundir.summary_text({"c": [float("nan")] * 100})



def test_summary_numbers_list_puts_none_for_non_finite():
    from world_sim.summary import _nums

    a = np.array([1.0, np.nan, -np.inf, 2.5, np.inf, -0.0])
    out = _nums(a)
    assert out == [1.0, None, None, 2.5, None, -0.0]
    assert all(type(x) is float for x in out if x is not None)
