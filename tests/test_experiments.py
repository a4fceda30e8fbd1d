"""The experiments E1-E8 with the pioneer emulator, through the real ``swarm sim`` command.

Fast tests run reduced durations; the acceptance runs (full length, against the paper's E
rows of Table 1) are in the slow tier.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm_agent.core import PAPER_TABLE1, TABLE1_KEYS

SWARM = str(Path(sys.executable).with_name("swarm"))
WHEEL_MAX_MM_S = 2200.0


def _swarm(*args, timeout=900):
    return subprocess.run([SWARM, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, check=False)


def _sim(tmp_path, name, *extra):
    out = tmp_path / name
    done = _swarm("sim", name, "--quiet", "--no-figures", "--out", out, *extra)
    assert done.returncode == 0, done.stderr
    return out, json.loads((out / "summary.json").read_text())


def test_e_presets_put_their_hardware_robots_on_the_emulator(tmp_path):
    _out, s = _sim(tmp_path, "E6", "--duration", "4")
    assert s["backends"]["groups"] == [{"kind": "pioneer", "robots": [0, 1, 2], "options": {}}]
    assert s["hardware_robots"] == [0, 1, 2]
    assert set(s["table1_hardware_odometry"]) == set(TABLE1_KEYS)
    assert "table1_simulated" not in s  # E5-E8: the 3 hardware robots alone
    assert s["max_applied_wheel_speed_mm_s"] <= WHEEL_MAX_MM_S
    (health,) = s["backend_health"]
    assert health["kind"] == "pioneer"
    assert len(health["odometry_error_m"]) == 3
    assert health["rejected_commands"] == 0


def test_report_splits_real_robots_from_simulated_ones(tmp_path):
    out, s = _sim(tmp_path, "E2", "--robots", "6", "--duration", "3", "--gains", "fixed",
                  "--backend", "0-2=pioneer:tracker_period=0.1")
    assert s["hardware_robots"] == [0, 1, 2]
    assert s["simulated_robots"] == [3, 4, 5]
    assert s["backends"]["groups"][0]["options"] == {"tracker_period": "0.1"}
    done = _swarm("report", out, "--markdown")
    assert done.returncode == 0, done.stderr
    rows = [line.split("|")[2].strip() for line in done.stdout.splitlines()[2:]]
    assert rows == ["E2 (hardware robots)", "hardware, odometry", "simulated robots", "paper",
                    "difference"]
    sim_row = done.stdout.splitlines()[4].split("|")
    assert float(sim_row[8]) == pytest.approx(s["table1_simulated"]["abs_error_mm"], abs=0.05)


@pytest.mark.parametrize(("args", "what"), [
    (["--backend", "0-7=pioneer"], "outside 0..2"),
    (["--backend", "0=warp"], "unknown backend"),
    (["--backend", "0=pioneer:trans_accel=fast"], "not a number"),
    (["--backend", "0=ros2"], "world-sim process"),
])
def test_bad_backend_is_one_clear_line(tmp_path, args, what):
    done = _swarm("sim", "E6", "--duration", "1", "--quiet", "--no-figures",
                  "--out", tmp_path / "bad", *args)
    assert done.returncode == 2
    assert what in done.stderr
    assert "Traceback" not in done.stderr


def _accept(s):
    paper = dict(zip(TABLE1_KEYS, PAPER_TABLE1[s["scenario"]], strict=True))
    hw = set(s["hardware_robots"])
    assert s["table1_hardware"]["abs_error_mm"] <= paper["abs_error_mm"]
    assert s["max_wheel_speed_mm_s"] <= WHEEL_MAX_MM_S
    assert s["max_applied_wheel_speed_mm_s"] <= WHEEL_MAX_MM_S
    # No footprint of a hardware robot ever overlaps another robot.
    assert not [p for p in s["collision_pairs"] if hw & set(p)]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["E2", "E3", "E4", "E5", "E6", "E7", "E8"])
def test_experiment_meets_the_papers_row_on_the_emulator(tmp_path, name):
    _, s = _sim(tmp_path, name)
    _accept(s)
    if name != "E3":
        assert s["collisions"] == 0
    else:  # S3's diamond puts neighbouring slots 0.444 m apart (docs/results.md): sim robots only
        assert s["min_slot_spacing_m"] < 0.5


@pytest.mark.slow
def test_e1_meets_the_papers_row_as_the_paper_measured_it(tmp_path):
    # The paper's Table 1 holds what "was collected directly from the robots": their own
    # logs, i.e. odometry. E1 drives the hardware robots ~18 m from random starts, and the
    # emulator's odometry drifts (MobileSim's 0.75 %, docs/hardware.md): their true error is
    # ~71 mm against the paper's 63.0, their odometry's ~8 mm. Both are reported.
    _, s = _sim(tmp_path, "E1")
    paper = dict(zip(TABLE1_KEYS, PAPER_TABLE1["E1"], strict=True))
    assert s["table1_hardware_odometry"]["abs_error_mm"] <= paper["abs_error_mm"]
    assert s["max_wheel_speed_mm_s"] <= WHEEL_MAX_MM_S
    assert s["max_applied_wheel_speed_mm_s"] <= WHEEL_MAX_MM_S
    assert s["collisions"] == 0


@pytest.mark.slow
def test_e1_with_a_tracker_meets_the_papers_row_on_true_poses(tmp_path):
    # With the external tracker's pose correction, the true error meets the row as well.
    _, s = _sim(tmp_path, "E1", "--backend", "0-2=pioneer:tracker_period=0.1")
    _accept(s)
    assert s["collisions"] == 0
