"""The sweep's robustness axes: impairment sets, starts, backends, spacing (issue 28).

Real runs (world_sim.engine.simulate through the sweep's own cell runner), real files, the
real ``swarm`` command for the CLI's exit code; short runs of a few robots.
"""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm_agent.core import RobotParams, get_scenario
from swarm_agent.rulebase_io import load_rulebase
from world_sim.engine import simulate
from world_sim.impair import ImpairedLink, Impairments
from world_sim.summary import summarize
from world_sim.sweep import parse_spec, run_cell
from world_sim.sweep.cell import converge_time, converged
from world_sim.sweep.plots import write_box_plots

BIN = Path(sys.executable).parent


def _swarm(*args, timeout=120):
    return subprocess.run([str(BIN / "swarm"), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, check=False)


@pytest.mark.parametrize(("data", "words"), [
    ({"impairments": {"x": {"loss": 1.5}}}, r"impairments\.x: loss must be a number in \[0, 0.99\]"),
    ({"impairments": {"x": {"loss": -0.1}}}, r"impairments\.x: loss"),
    ({"impairments": {"x": {"range_noise_m": float("nan")}}}, "range_noise_m"),
    ({"impairments": {"x": {"bearing_noise_rad": 4.0}}}, "bearing_noise_rad"),
    ({"impairments": {"x": {"state_delay_s": 0.07}}}, "whole number of control periods"),
    ({"impairments": {"x": {"cmd_delay_s": 0.03}}}, "cmd_delay_s"),
    ({"impairments": {"x": {"cmd_delay_s": "slow"}}}, "expected a number"),
    ({"impairments": {"x": {"lag": 1}}}, "unknown impairment"),
    ({"impairments": {"x": 3}}, "expected a table of impairments"),
    ({"impairments": {}}, "named impairment sets"),
    ({"impairments": {"a": {}, "b": {"loss": 0.0}}}, "same settings"),
    ({"starts": ["nowhere"]}, "unknown start"),
    ({"backends": ["warp"]}, "backends: unknown backend"),
    ({"backends": ["pioneer", "pioneer"]}, "repeats"),
    ({"spacing": "wide"}, "spacing"),
])
def test_bad_robustness_axes_are_rejected_with_the_key_named(data, words):
    with pytest.raises(ValueError, match=words):
        parse_spec({"scenarios": ["S2"], "seeds": 1, **data})


def test_cli_rejects_a_bad_impairment_with_exit_2_in_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('scenarios = ["S1"]\nseeds = 2\n[impairments.lossy]\nloss = 2.0\n')
    done = _swarm("sweep", bad, "--dry-run")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().count("\n") == 0
    assert "impairments.lossy: loss must be a number in [0, 0.99]" in done.stderr
    good = tmp_path / "ok.toml"
    good.write_text('scenarios = ["S1"]\nseeds = 2\nrobots = [10, 50]\nspacing = "auto"\n'
                    'starts = ["random"]\nbackends = ["", "pioneer"]\n'
                    '[impairments.none]\n[impairments.lossy]\nloss = 0.3\n')
    done = _swarm("sweep", good, "--dry-run")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("16 cells")


def test_the_exact_link_keeps_the_cell_keys_of_older_sweeps():
    """Axes at their defaults do not enter the hash: a resumed old sweep re-runs nothing."""
    old = parse_spec({"scenarios": ["S2"], "seeds": [0], "robots": [4], "duration": 1.0})
    new = parse_spec({"scenarios": ["S2"], "seeds": [0], "robots": [4], "duration": 1.0,
                      "starts": ["preset"], "backends": [""], "spacing": "paper",
                      "impairments": {"exact": {}, "lossy": {"loss": 0.2}}})
    assert new.cells[0].key == old.cells[0].key
    assert new.cells[1].key != old.cells[0].key


AXES = {
    "range_noise": {"impairments": {"x": {"range_noise_m": 0.05}}},
    "bearing_noise": {"impairments": {"x": {"bearing_noise_rad": 0.1}}},
    "state_delay": {"impairments": {"x": {"state_delay_s": 0.1}}},
    "cmd_delay": {"impairments": {"x": {"cmd_delay_s": 0.1}}},
    "loss": {"impairments": {"x": {"loss": 0.3}}},
    "random_start": {"starts": ["random"]},
    "pioneer": {"backends": ["pioneer"]},
    "team_size": {"robots": [10], "spacing": "auto"},
}


def _exact_row(scenario, robots, duration, seed=0):
    """The preset run through simulate and summarize in this process, no axis set."""
    sc = get_scenario(scenario)
    p = parse_spec({"scenarios": [scenario], "seeds": 1}).cells[0].controller_params()
    log = simulate(sc, robots=robots, duration=duration, dt=0.05, seed=seed, params=p,
                   robot=RobotParams(), rulebase=load_rulebase())
    return log, summarize(log, scenario=sc, robots=robots, duration=duration, dt=0.05, seed=seed,
                          params=p, robot=RobotParams())


@pytest.mark.parametrize("axis", list(AXES))
def test_one_short_run_of_each_axis_produces_a_row_that_departs_from_the_exact_run(axis):
    # S3 starts on the diamond, neighbouring slots 0.444 m apart: task 1 acts from t = 0,
    # so the sensed closest robot matters from the first step
    spec = parse_spec({"scenarios": ["S3"], "seeds": [0], "duration": 3.0, **AXES[axis]})
    (cell,) = spec.cells
    row = run_cell(cell.to_dict())
    assert row["status"] == "ok", row["error"]
    for k in ("abs_error_mm", "worst_robot_abs_error_mm", "min_separation_m"):
        assert math.isfinite(row[k])
    assert isinstance(row["converged"], bool)
    assert row["worst_robot_abs_error_mm"] >= row["abs_error_mm"]
    _, exact = _exact_row("S3", 21, 3.0)  # the preset: 21 robots, no axis set
    assert abs(row["abs_error_mm"] - exact["table1"]["abs_error_mm"]) > 1e-6, axis
    assert (row["abs_error_odometry_mm"] is not None) == (axis == "pioneer")


def test_a_row_of_the_exact_link_is_the_engines_own():
    spec = parse_spec({"scenarios": ["S2"], "seeds": [0], "robots": [4], "duration": 3.0,
                       "impairments": {"none": {}}})
    row = run_cell(spec.cells[0].to_dict())
    log, exact = _exact_row("S2", 4, 3.0)
    assert row["abs_error_mm"] == exact["table1"]["abs_error_mm"]
    # the converge time's team error is Table 1's abs error at the last sample (rtol 1e-9)
    err = np.hypot(*(log.q[-1, :, :2] - log.q_d[-1, :, :2]).T).mean() * 1000.0
    assert err == pytest.approx(exact["table1"]["abs_error_mm"], rel=1e-9)
    assert row["converged"] is bool(err < 10.0)  # on the slots from the start: converged at 0
    assert row["converge_time_s"] == 0.0


def test_converge_time_is_the_first_time_the_error_stays_under():
    t = np.arange(6) * 0.5
    assert converge_time(t, np.array([30.0, 9.0, 12.0, 8.0, 5.0, 4.0])) == 1.5
    assert converge_time(t, np.array([9.0, 8.0, 7.0, 6.0, 5.0, 4.0])) == 0.0
    assert math.isnan(converge_time(t, np.array([9.0, 8.0, 7.0, 6.0, 5.0, 11.0])))
    ok = {"abs_error_mm": 7.0, "worst_robot_abs_error_mm": 9.0, "saturation_events": 0,
          "collisions": 0, "min_separation_m": 0.55}
    assert converged(ok)
    for k, v in (("abs_error_mm", 10.0), ("worst_robot_abs_error_mm", 50.0),
                 ("saturation_events", 1), ("collisions", 1), ("min_separation_m", 0.49)):
        assert not converged({**ok, k: v}), k
    assert not converged({**ok, "abs_error_mm": None})


def test_the_link_delays_loses_and_blurs_as_specified():
    n, dt = 3, 0.05
    q = np.zeros((n, 3))
    obstacle = np.array([[1.0, 0.0], [np.nan, np.nan], [0.0, 2.0]])
    prev, nxt = np.array([2, 0, 1]), np.array([1, 2, 0])
    link = ImpairedLink(Impairments(state_delay_s=0.1, cmd_delay_s=0.05), n, dt=dt, seed=1)
    seen = [link.inputs(q + k, np.zeros((n, 2)) + k, obstacle, prev, nxt).q[0, 0]
            for k in range(4)]
    assert seen == [0.0, 0.0, 0.0, 1.0]  # two periods old, the start's before
    out = [link.command(np.full((n, 2), k + 1.0))[0, 0] for k in range(3)]
    assert out == [0.0, 1.0, 2.0]  # one period late, still before the first
    noisy = ImpairedLink(Impairments(range_noise_m=0.1, bearing_noise_rad=0.1), n, dt=dt,
                         seed=1).inputs(q, np.zeros((n, 2)), obstacle, prev, nxt).obstacle
    assert np.isnan(noisy[1]).all()
    assert np.isfinite(noisy[[0, 2]]).all()
    assert not np.allclose(noisy[[0, 2]], obstacle[[0, 2]])
    lossy = ImpairedLink(Impairments(loss=0.5), 200, dt=dt, seed=2)
    q200 = np.zeros((200, 3))
    p200 = np.roll(np.arange(200), 1)
    lossy.inputs(q200, np.zeros((200, 2)), np.zeros((200, 2)), p200, p200)
    got = lossy.inputs(q200 + 1.0, np.zeros((200, 2)), np.zeros((200, 2)), p200, p200).q
    kept = float((got[:, 0] == 1.0).mean())
    assert 0.35 < kept < 0.65  # about half the states got through (200 draws, ~4 sigma)
    assert set(np.unique(got[:, 0])) <= {0.0, 1.0}  # the rest is the last one received


def test_box_plots_from_real_rows_are_non_empty_pngs(tmp_path):
    spec = parse_spec({"scenarios": ["S2"], "seeds": [0, 1], "robots": [4], "duration": 2.0,
                       "impairments": {"none": {}, "lossy": {"loss": 0.3}}})
    from world_sim.sweep.runner import _settings

    rows = [{**_settings(c), **run_cell(c.to_dict())} for c in spec.cells]
    assert all(r["status"] == "ok" for r in rows)
    paths = write_box_plots(tmp_path, rows)
    names = {p.name for p in paths}
    assert {"box_abs_error_mm.png", "box_converge_time_s.png"} <= names
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n")
        assert len(data) > 5000
