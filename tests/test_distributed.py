"""The distributed runtime: a team of real processes on a real Zenoh router on loopback.

Whole runs (``swarm run``): lockstep equals the in-process run, real time converges, and
the launcher's teardown leaves nothing behind. A running team's operations (live shape,
stop, two teams, bad input) are in test_live_team.py.

Every wait is on a liveliness token, a message or a process exit, with a bound; every
process is torn down in a fixture or a ``finally``, also when the test fails.
"""

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from faultkit import STARTUP_S
from prockit import end_run, processes_of, wait_until
from runkit import assert_same_summary, reference

from world_sim.rundir import read_run_dir

pytestmark = pytest.mark.zenoh

SWARM = str(Path(sys.executable).parent / "swarm")


def _swarm_run(args, out, tmp_path, *, timeout):
    done = subprocess.run([SWARM, "run", *args, "--out", str(out), "--quiet",
                           "--logs", str(tmp_path / "logs")],
                          capture_output=True, text=True, timeout=timeout, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return read_run_dir(out)


# ------------------------------------------------------------------------- lockstep


def test_lockstep_run_equals_in_process(tmp_path):
    out = tmp_path / "run"
    summary, logs = _swarm_run(["S2", "--robots", "5", "--duration", "15", "--gains", "fuzzy",
                                "--no-figures"], out, tmp_path, timeout=240)
    assert_same_summary(reference("S2", 5, 15.0, gains="fuzzy"), summary)
    d = summary["distributed"]
    assert d["missing_commands"] == 0
    assert d["deadline_misses"] == 0
    assert len(logs) == 5
    assert len(logs[0]["t"]) == 301


def test_launch_reports_progress_from_the_team_clock_to_the_last_step(tmp_path):
    """The launcher's progress comes from the newest tick, polled (no Python per tick)."""
    from swarm_agent.core import ControllerParams, get_scenario
    from swarm_agent.launcher import RunConfig, launch

    seen = []
    cfg = RunConfig(scenario=get_scenario("S2"), robots=3, out=tmp_path / "run",
                    mode="lockstep", duration=4.0, params=ControllerParams(gains="fixed"),
                    figures=False, team="progress")
    summary = launch(cfg, progress=lambda k, total: seen.append((k, total)))
    steps = summary["distributed"]["steps"]
    assert seen, "no progress reported"
    assert seen[-1] == (steps, steps)  # the final tick
    assert all(total == steps for _, total in seen)
    assert all(a <= b for (a, _), (b, _) in itertools.pairwise(seen))
    assert len(seen) <= 10 * summary["distributed"]["wall_time_s"] + 20  # polled, not per tick


@pytest.mark.slow
def test_lockstep_21_robots_full_s2_equals_in_process(tmp_path):
    out = tmp_path / "run"
    summary, _ = _swarm_run(["S2", "--robots", "21", "--gains", "fuzzy"], out, tmp_path,
                            timeout=1800)
    assert_same_summary(reference("S2", 21, 300.0, gains="fuzzy"), summary)
    assert summary["distributed"]["missing_commands"] == 0


# ------------------------------------------------------------------------- real time


def _mean_error(logs, k):
    return float(np.mean([math.hypot(g["x"][k] - g["x_d"][k], g["y"][k] - g["y_d"][k])
                          for g in logs]))


def test_realtime_run_converges(tmp_path):
    out = tmp_path / "rt"
    summary, logs = _swarm_run(["E5", "--mode", "realtime", "--duration", "12", "--dt", "0.05",
                                "--gains", "fixed", "--no-figures"], out, tmp_path, timeout=240)
    errs = [_mean_error(logs, k) for k in range(0, len(logs[0]["t"]), 40)]
    assert errs[-1] < 0.25 < errs[0]
    assert errs[-1] < 0.1 * errs[0]
    d = summary["distributed"]
    assert d["mode"] == "realtime"
    assert 0.0 <= d["jitter_ms"]["p50"] < 20.0
    assert 0.7 < d["real_time_factor"] < 1.05


@pytest.mark.slow
def test_realtime_s2_within_twice_the_lockstep_error(tmp_path):
    lock, _ = _swarm_run(["S2", "--gains", "fuzzy", "--no-figures"], tmp_path / "lock",
                         tmp_path, timeout=1800)
    rt, _ = _swarm_run(["S2", "--mode", "realtime", "--gains", "fuzzy", "--no-figures"],
                       tmp_path / "rt", tmp_path, timeout=1800)
    assert rt["table1"]["abs_error_mm"] <= 2.0 * lock["table1"]["abs_error_mm"]


# ------------------------------------------------------------------------- teardown


def _start_long_run(tmp_path):
    proc = subprocess.Popen([SWARM, "run", "S2", "--robots", "4", "--duration", "3000",
                             "--gains", "fixed", "--no-figures", "--quiet",
                             "--out", str(tmp_path / "long")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    return proc


def _is_world(argv):
    return b"world_sim.cli" in argv


@pytest.mark.parametrize("how", ["child-crash", "ctrl-c"])
def test_teardown_leaves_no_orphans_and_no_summary(tmp_path, how):
    proc = _start_long_run(tmp_path)
    try:
        wait_until(lambda: any(_is_world(a) for _, a in processes_of(proc.pid)), timeout=STARTUP_S,
                   what="the world-sim to start")
        kids = processes_of(proc.pid)
        assert len(kids) == 1 + 4 + 1  # shape server, agents, world-sim
        if how == "child-crash":
            agent = next(p for p, a in kids if b"--id" in a and a[a.index(b"--id") + 1] == b"2")
            os.kill(agent, signal.SIGKILL)
        else:
            proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)  # the teardown watchdog's bound is 30 s
        if b"teardown did not finish" in err:  # Ctrl-C still ended it: report where it hung
            warnings.warn("the launcher's teardown hung and its watchdog ended it:\n"
                          + err.decode(errors="replace"), stacklevel=1)
        assert proc.returncode == (1 if how == "child-crash" else 130)
        assert (b"agent-02 exited" if how == "child-crash" else b"interrupted") in err
        assert processes_of(proc.pid) == []
        assert not (tmp_path / "long" / "summary.json").exists()
    finally:
        end_run(proc)


@pytest.mark.slow
def test_keep_going_survives_an_agent_death_and_respaces(tmp_path):
    out = tmp_path / "kg"
    proc = subprocess.Popen([SWARM, "run", "S2", "--robots", "5", "--duration", "30", "--dt", "0.1",
                             "--mode", "realtime", "--gains", "fixed", "--keep-going",
                             "--no-figures", "--quiet", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        wait_until(lambda: any(_is_world(a) for _, a in processes_of(proc.pid)), timeout=STARTUP_S,
                   what="the world-sim to start")
        # The world-sim's first roster follows its readiness; give the run 5 s of team time.
        wait_until(lambda: (out / "robot_00.csv").exists()
                   and len((out / "robot_00.csv").read_text().splitlines()) > 50,
                   timeout=120, what="five seconds of logged run")
        agent = next(p for p, a in processes_of(proc.pid)
                     if b"--id" in a and a[a.index(b"--id") + 1] == b"2")
        os.kill(agent, signal.SIGKILL)
        _, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, err[-2000:]
        assert b"agent-02 exited" in err
        summary = json.loads((out / "summary.json").read_text())
        events = summary["distributed"]["roster_events"]
        assert any(2 not in e.get("live", [2]) for e in events), events
        assert processes_of(proc.pid) == []
    finally:
        end_run(proc)
