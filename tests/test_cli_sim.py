"""``swarm sim`` and ``swarm report`` as real subprocesses, on real files."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from swarm_agent.cli import sim_settings
from swarm_agent.core import TABLE1_KEYS, get_scenario, per_robot_table1
from world_sim.figures import FIGURE_NAMES
from world_sim.rundir import read_run_dir, stack_columns

SWARM = str(Path(sys.executable).with_name("swarm"))
ROBOTS = 5


def _swarm(*args, cwd=None, timeout=120):
    return subprocess.run([SWARM, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, check=False)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "s2"
    done = _swarm("sim", "S2", "--robots", ROBOTS, "--duration", 10, "--gains", "fixed",
                  "--out", out, "--quiet")
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert str(out) in done.stdout
    return out


def test_run_dir_holds_every_file(run_dir):
    names = {p.name for p in run_dir.iterdir()}
    expected = {f"robot_{i:02d}.csv" for i in range(ROBOTS)}
    expected |= {"summary.json", "formation.gif", *FIGURE_NAMES}
    assert expected <= names
    assert not [n for n in names if n.startswith(".")]  # no temporary files left


def test_summary_matches_the_logs(run_dir):
    summary, logs = read_run_dir(run_dir)
    assert summary["scenario"] == "S2"
    assert summary["robots"] == ROBOTS
    assert summary["duration_s"] == 10.0
    assert summary["dt_s"] == 0.05
    assert summary["samples"] == 201 == logs[0]["t"].size
    assert summary["params"]["controller"]["gains"] == "fixed"
    assert summary["code_version"].startswith("nsb-swarm ")
    assert summary["saturation_events"] == int(sum(r["saturated"].sum() for r in logs))
    assert summary["max_wheel_speed_mm_s"] <= 2200.0 + 1e-9
    assert summary["collisions"] == 0
    assert summary["min_separation_m"] > 0.5
    per = per_robot_table1(stack_columns(logs, ("x", "y", "theta")),
                           stack_columns(logs, ("x_d", "y_d", "theta_d")),
                           stack_columns(logs, ("vL", "vR")))
    for k in TABLE1_KEYS:
        np.testing.assert_allclose(per[k], summary["per_robot"][k], rtol=1e-6, atol=1e-4)
        assert summary["table1"][k] == pytest.approx(float(np.mean(per[k])), rel=1e-6, abs=1e-4)
    activity = np.mean([r["task2"].mean() for r in logs])
    assert summary["task_activity"]["task2"] == pytest.approx(activity)


def test_figures_are_valid_images(run_dir):
    for name in FIGURE_NAMES:
        with Image.open(run_dir / name) as im:
            assert im.format == "PNG"
            im.verify()
        with Image.open(run_dir / name) as im:
            assert min(im.size) >= 300
            # Not blank: a figure has many colours.
            assert len(im.convert("RGB").getcolors(maxcolors=1 << 20) or []) > 10
    with Image.open(run_dir / "formation.gif") as gif:
        assert gif.format == "GIF"
        assert 1 < gif.n_frames <= 100
        assert max(gif.size) <= 600


def test_report_shows_the_paper_row(run_dir):
    done = _swarm("report", run_dir)
    assert done.returncode == 0, done.stderr
    for value in ("-395.7", "596.3", "-604.1", "383.7", "1986.0", "62.3"):
        assert value in done.stdout
    assert "difference" in done.stdout
    md = _swarm("report", run_dir, run_dir, "--markdown")
    assert md.returncode == 0, md.stderr
    assert "| paper | -395.7 | 596.3 | -604.1 | 383.7 | 1986.0 | 62.3 | 3.1 |" in md.stdout
    summary = json.loads((run_dir / "summary.json").read_text())
    travelled = summary["table1"]["travelled_mm"]
    assert f"{travelled:.1f}" in md.stdout
    assert f"({100 * (travelled - 1986.0) / 1986.0:+.1f}%)" in md.stdout
    assert md.stdout.count("| paper |") == 2
    # 5 robots for 10 s against the paper's 21 robots over 300 s: said, on stderr, per run.
    warning = (f"swarm report: warning: {run_dir}: the run differs from the paper's S2 row: "
               "5 robots, the paper's row has 21; 10 s, the paper's row has 300 s")
    assert done.stderr.strip() == warning
    assert md.stderr.strip().splitlines() == [warning, warning]


def test_sim_prints_table_next_to_paper(tmp_path):
    # Fuzzy gains with the shipped rule base (the default).
    done = _swarm("sim", "S2", "--robots", 3, "--duration", 2,
                  "--no-figures", "--out", tmp_path / "r")
    assert done.returncode == 0, done.stderr
    assert "1986.0" in done.stdout
    assert "paper" in done.stdout
    assert str(tmp_path / "r") in done.stdout
    assert not (tmp_path / "r" / "trajectories.png").exists()
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["params"]["controller"]["gains"] == "fuzzy"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["S9"], "unknown scenario"),
        (["S2", "--robots", "0"], "--robots"),
        (["S2", "--dt", "0"], "--dt"),
        (["S2", "--duration", "-3"], "--duration"),
        (["S2", "--gains", "adaptive"], "--gains must be one of fuzzy, fixed, oracle"),
        (["S2", "--composition", "mixed"], "--composition must be one of"),
        (["S2", "--heading", "north"], "--heading must be one of"),
        (["S2", "--gains", "fuzzy", "--rulebase", "{tmp}/missing.json"], "rule base"),
        (["S2", "--gains", "fuzzy", "--rulebase", "{tmp}/bad.json"], "rule base"),
        (["S2", "--gains", "fixed", "--out", "{tmp}/bad.json/run"], "--out"),
        (["S2", "--param", "bogus=1"], "unknown controller setting 'bogus'"),
        (["S2", "--param", "barrier_rate"], "NAME=VALUE"),
        (["S2", "--param", "barrier_rate=fast"], "needs a number"),
        (["S2", "--param", "detour_clearance=-1"], "detour_clearance must be in"),
        # was a MemoryError traceback; an in-memory (CSV) log of 100,000 robots does not fit
        (["S2", "--robots", "100000", "--log", "csv"], "GiB are available"),
        (["S3", "--robots", "200", "--spacing", "paper"], "closer than two footprint radii"),
        (["S3", "--robots", "100000"], "beyond the shape's bounds"),  # bounds: 1e7 m and s
        (["S2", "--spacing", "0.3"], "--spacing must be more than two footprint radii"),
        (["S2", "--spacing", "wide"], "--spacing must be auto, paper or a distance"),
    ],
)
def test_bad_input_exits_2_without_traceback(tmp_path, args, needle):
    (tmp_path / "bad.json").write_text("{not json")
    args = [a.format(tmp=tmp_path) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "run")]
    done = _swarm("sim", *args, "--quiet")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert needle in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "run" / "summary.json").exists()


def test_a_large_team_grows_its_shape_and_records_the_factor(tmp_path):
    from swarm_agent.core.scaling import slot_clearance

    c = sim_settings.sim_config("S2-1k", robots=None, duration=1.0, dt=0.05, seed=0, gains="fixed",
                        composition="paper", heading=None, out=tmp_path / "c", quiet=True,
                        figures=False, rulebase=None)
    assert c.robots == 1000
    assert c.team_scale == pytest.approx(47.44, rel=1e-3)
    assert slot_clearance(c.scenario.schedule, 1000) == pytest.approx(2.3847, rel=1e-4)
    paper = sim_settings.sim_config("S2", robots=None, duration=1.0, dt=0.05, seed=0, gains="fixed",
                            composition="paper", heading=None, out=tmp_path / "p", quiet=True,
                            figures=False, rulebase=None)
    assert paper.team_scale == 1.0
    assert paper.scenario is get_scenario("S2")  # the paper's preset, untouched
    # The paper's S3 starts with two slots 0.444 m apart; it runs as the paper ran it.
    s3 = sim_settings.sim_config("S3", robots=None, duration=1.0, dt=0.05, seed=0, gains="fixed",
                         composition="paper", heading=None, out=tmp_path / "s3", quiet=True,
                         figures=False, rulebase=None)
    assert s3.scenario is get_scenario("S3")
    done = _swarm("sim", "S1", "--robots", 30, "--duration", 0.5, "--gains", "fixed",
                  "--no-figures", "--out", tmp_path / "r")
    assert done.returncode == 0, done.stderr
    assert "shape grown x1.428" in " ".join(done.stdout.split())  # the line may wrap
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["team_scale"] == pytest.approx(1.428, abs=1e-3)
    assert summary["schedule"]["a_i"] == pytest.approx(8.0 * summary["team_scale"])


def test_param_reaches_the_controller_and_the_summary(tmp_path):
    done = _swarm("sim", "S2", "--robots", "3", "--duration", "1", "--gains", "fixed",
                  "--param", "detour_clearance=0", "--param", "barrier-rate=3.5", "--quiet",
                  "--no-figures", "--out", str(tmp_path / "r"))
    assert done.returncode == 0, done.stderr
    ctrl = json.loads((tmp_path / "r" / "summary.json").read_text())["params"]["controller"]
    assert ctrl["detour_clearance"] == 0.0
    assert ctrl["barrier_rate"] == 3.5


def test_report_of_bad_dirs_exits_2(tmp_path):
    done = _swarm("report", tmp_path)
    assert done.returncode == 2
    assert "no summary.json" in done.stderr
    (tmp_path / "summary.json").write_text("[1, 2")
    done = _swarm("report", tmp_path)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert "cannot read" in done.stderr


def test_missing_shipped_rulebase_is_a_user_error(monkeypatch):
    import swarm_agent.rulebase_io as rio

    monkeypatch.setattr(rio, "DEFAULT_RULEBASE", "no-such-rulebase.json")
    with pytest.raises(sim_settings.BadInputError, match="swarm fuzzy identify"):
        sim_settings._rulebase("fuzzy", None)


def test_run_takes_the_same_param_option_and_checks_it_first(tmp_path):
    done = _swarm("run", "S2", "--robots", "3", "--param", "detour_clearance=-2",
                  "--out", str(tmp_path / "r"))
    assert done.returncode == 2
    assert "detour_clearance must be in" in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "r" / "summary.json").exists()
