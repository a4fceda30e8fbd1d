"""Bad command lines and config files exit 2 with a clear message; legal but infeasible shapes warn."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm_agent.bus import keys
from swarm_agent.bus.session import LivelinessWatch, embedded_router
from swarm_agent.core import ControllerParams, RobotParams, ShapeSchedule, get_scenario
from swarm_agent.core.feasibility import spacing_report
from swarm_agent.core.scenarios import Scenario
from swarm_agent.procgroup import ProcessGroup
from world_sim.engine import simulate

BIN = Path(sys.executable).parent


def _run(argv, timeout=120):
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, check=False,
                          stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cfg")
    (d / "broken.json").write_text("{not json")
    (d / "typo.json").write_text(json.dumps({"robots": 3, "robts": 4}))
    (d / "neg.toml").write_text("rate_hz = -2.0\nid = 1\nrobots = 3\n")
    return d


# (argv, the words the message must hold): the fast tier covers each kind of error once
FAST_CASES = [
    (["swarm-agent", "--id", "-1", "--robots", "3"], "robot id must be an integer in [0, 9999]"),
    (["swarm-agent", "--id", "2", "--neighbors", "2,3"], "cannot be its own neighbour"),
    (["swarm-agent", "--id", "1", "--robots", "3", "--rate", "-5"], "rate_hz must be in [0.1"),
    (["swarm-agent", "--id", "1", "--robots", "3", "--config", "{d}/missing.json"],
     "cannot read config file"),
    (["swarm-agent", "--id", "1", "--robots", "3", "--config", "{d}"], "Is a directory"),
    (["world-sim", "--scenario", "S9"], "unknown scenario 'S9'; choose one of S1"),
    (["world-sim", "--scenario", "S2", "--rate", "-1"], "--rate must be positive"),
    (["world-sim", "--scenario", "S2", "--config", "{d}/typo.json"],
     "unknown config option(s) ['robts']; allowed:"),
    (["swarm", "run", "S2", "--agent-rate", "-1"], "--agent-rate must be in [0.1, 1000]"),
    (["swarm", "stop", "--connect", "nonsense"], "endpoint must look like 'tcp/HOST:PORT'"),
    (["swarm", "shape", "set", "--a", "-1", "--connect", "tcp/127.0.0.1:1"],
     "a_m must be finite and in [1e-06"),
    # refused before connecting (issue 30: it went to the shape server): exit 2, not 1
    (["swarm", "shape", "set", "--a", "3", "--star-offset", "5", "--connect", "tcp/127.0.0.1:1"],
     "|star offset| must be below a so that the radii stay positive, got 5 with a 3"),
]
SLOW_CASES = [
    (["swarm-agent", "--id", "5", "--robots", "3"], "ids must be below --robots 3"),
    (["swarm-agent", "--config", "{d}/neg.toml"], "rate_hz must be in [0.1"),
    (["swarm-agent", "--id", "1", "--robots", "3", "--config", "{d}/broken.json"],
     "cannot read config file"),
    (["swarm-agent", "--id", "1", "--robots", "3", "--faults", "state:drop=3"],
     "fault drop must be in [0.0, 1.0]"),
    (["swarm-agent", "--id", "1", "--robots", "3", "--nice", "40"], "--nice must be in [0, 19]"),
    (["swarm", "run", "S2", "--agent-nice", "-1"], "--agent-nice must be an integer in [0, 19]"),
    (["world-sim", "--scenario", "S2", "--roster-policy", "shrink"], "one of ('respace', 'hold')"),
    (["shape-server", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["swarm", "run", "S2", "--mode", "fast"], "--mode must be one of lockstep, realtime"),
    (["swarm", "run", "S2", "--roster-policy", "x"], "--roster-policy must be one of respace"),
    (["swarm", "sim", "S2", "--dt", "-1"], "--dt must be a positive number"),
    (["swarm", "shape", "set", "--m", "0", "--connect", "tcp/127.0.0.1:1"], "allowed: --a and --b"),
]
CASES = [*FAST_CASES, *(pytest.param(*c, marks=pytest.mark.slow) for c in SLOW_CASES)]


def _id(case):
    argv = case.values[0] if hasattr(case, "values") else case[0]
    return " ".join(argv[:4])


@pytest.mark.parametrize(("argv", "words"), CASES, ids=[_id(c) for c in CASES])
def test_bad_input_exits_2_with_a_clear_message(files, argv, words):
    argv = [str(BIN / argv[0]), *(a.replace("{d}", str(files)) for a in argv[1:])]
    done = _run(argv)
    out = done.stdout + done.stderr
    assert done.returncode == 2, out
    assert words in out, out
    assert "Traceback" not in out


def test_run_dir_is_never_overwritten_without_force(tmp_path):
    out = tmp_path / "run"
    first = _run([str(BIN / "swarm"), "sim", "S2", "--robots", "3", "--duration", "1",
                  "--gains", "fixed", "--no-figures", "--quiet", "--out", str(out)])
    assert first.returncode == 0, first.stderr
    stamp = (out / "summary.json").stat().st_mtime_ns
    again = _run([str(BIN / "swarm"), "sim", "S2", "--robots", "3", "--duration", "2",
                  "--gains", "fixed", "--no-figures", "--quiet", "--out", str(out)])
    assert again.returncode == 2
    assert "already holds a run" in again.stderr
    assert "--force" in again.stderr
    assert "Traceback" not in again.stderr
    assert (out / "summary.json").stat().st_mtime_ns == stamp
    forced = _run([str(BIN / "swarm"), "sim", "S2", "--robots", "3", "--duration", "2",
                   "--gains", "fixed", "--no-figures", "--quiet", "--out", str(out), "--force"])
    assert forced.returncode == 0, forced.stderr
    assert json.loads((out / "summary.json").read_text())["duration_s"] == 2.0


# ---------------------------------------------------------------------------- infeasible shapes


def test_spacing_report_names_the_minimum_spacing():
    s = get_scenario("S2").schedule
    ok = spacing_report(s, 21, t_from=0.0, t_to=300.0, radius=0.25)
    assert ok.feasible
    tight = spacing_report(ShapeSchedule(a_i=1.0, a_f=1.0, b_i=1.2, b_f=1.2), 21, t_from=0.0,
                           t_to=0.0, radius=0.25)
    assert not tight.feasible
    assert f"{tight.min_spacing_m:.3f} m" in tight.warning()
    assert "minimum slot spacing" in tight.warning()


def test_collision_avoidance_keeps_priority_on_an_infeasible_shape():
    s = ShapeSchedule(a_i=8.0, a_f=1.0, b_i=10.0, b_f=1.2, tau=10.0)
    rep = spacing_report(s, 21, t_from=0.0, t_to=40.0, radius=RobotParams().radius)
    assert rep.min_spacing_m < 0.7 * rep.footprint_m  # the slots overlap by far
    log = simulate(Scenario("X", "shrink", s, 21, 40.0), robots=21, duration=40.0, dt=0.05,
                   seed=0, params=ControllerParams(gains="fixed"), robot=RobotParams(),
                   rulebase=None)
    # Task 1 acts for most robots at the end and keeps them far apart than their slots.
    assert log.task1_active[-1].mean() > 0.5
    assert log.min_separation[-200:].min() > rep.min_spacing_m + 0.1
    assert np.isfinite(log.wheels).all()
    assert np.abs(log.wheels).max() <= RobotParams().wheel_max_speed + 1e-12


@pytest.mark.zenoh
def test_infeasible_shape_change_is_accepted_with_a_warning(tmp_path):
    with embedded_router() as router, LivelinessWatch(router.session, "swarm/**") as watch, \
            ProcessGroup(tmp_path) as group:
        group.start("shape", [sys.executable, "-m", "shape_server.cli", "--scenario", "S2",
                              "--team", "tight", "--connect", router.endpoint])
        watch.wait_for([keys.alive_key("tight", "shape", 0)], timeout=120)
        done = _run([str(BIN / "swarm"), "shape", "set", "--a", "1", "--b", "1.2", "--ramp-s", "0",
                     "--team", "tight", "--connect", router.endpoint])
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout)["schedule"]["a_f"] == 1.0  # accepted
        assert "warning: infeasible shape for 21 robots: the minimum slot spacing is" in done.stderr
        fine = _run([str(BIN / "swarm"), "shape", "set", "--a", "9", "--b", "10", "--ramp-s", "0",
                     "--team", "tight", "--connect", router.endpoint])
        assert fine.returncode == 0, fine.stderr
        assert "warning" not in fine.stderr
    assert "minimum slot spacing" in (tmp_path / "shape.log").read_text()


# Issue 13: each of these failed before (a traceback, a usage block, a silent start or the
# wrong words); each is now one line on stderr and exit 2. "{run}" is a fresh run directory,
# "{busy}" a port that a listening socket holds.
_RUN = ["swarm", "run", "S2", "--robots", "3", "--duration", "1", "--no-figures", "--quiet",
        "--out", "{run}"]
ONE_LINE_CASES = [
    ([*_RUN, "--router-port", "{busy}"], "--router-port {busy} on 127.0.0.1 is not free"),
    ([*_RUN, "--router-host", "no-such-host.invalid"], "--router-host 'no-such-host.invalid' "
     "does not resolve"),
    (["swarm-agent", "--id", "0", "--robots", "0"], "--robots must be an integer in [2, 10000]"),
    (["world-sim", "--scenario", "S2", "--out", "{d}/afile"], "--out {d}/afile is a file"),
    (["world-sim", "--scenario", "S2", "--out", "/proc/nsb-swarm/run"],
     "is not a writable directory"),
    ([*_RUN, "--cert-dir", "{d}/missing"], "--cert-dir {d}/missing does not exist"),
    ([*_RUN, "--cert-dir", "{d}/empty"], "--cert-dir {d}/empty lacks ca.pem"),
    ([*_RUN, "--cert-dir", "{d}/afile"], "--cert-dir {d}/afile is a file"),
    ([*_RUN, "--logs", "{d}/afile"], "--logs {d}/afile is a file"),
    ([*_RUN, "--console-port", "-1"], "--console-port must be a port number in [1, 65535]"),
    (["swarm-agent", "--id", "0", "--robots", "3", "--rulebase", "{d}/missing.json"],
     "--rulebase {d}/missing.json does not exist"),
    (["swarm-agent", "--id", "0", "--robots", "3", "--rulebase", "{d}"], "is not a file"),
    (["swarm", "shape", "set", "--a", "5", "--timeout", "nan", "--connect", "tcp/127.0.0.1:1"],
     "--timeout must be a finite number of seconds in (0, 600], got nan"),
    (["swarm", "shape", "set", "--a", "5", "--timeout", "inf", "--connect", "tcp/127.0.0.1:1"],
     "--timeout must be a finite number of seconds"),
    (["swarm", "shape", "set", "--a", "5", "--timeout", "-1", "--connect", "tcp/127.0.0.1:1"],
     "--timeout must be in (0, 600] s, got -1"),
    (["swarm", "sim", "S2", "--robots", "abc"], "Invalid value for '--robots'"),
    (["swarm-agent", "--id", "0", "--robots", "abc"], "--robots: invalid int value: 'abc'"),
    (["world-sim", "--scenario", "S2", "--robots", "abc"], "Invalid value for '--robots'"),
    ([*_RUN, "--router-port", "x"], "Invalid value for '--router-port'"),
    (["swarm", "deploy", "router", "--listen", "tls/127.0.0.1:1", "--robots", "2", "--cert-dir",
      "{d}/afile"], "--cert-dir {d}/afile is a file"),
    (["swarm", "stop", "--connect", "tcp/127.0.0.1:1", "--wait-s", "nan"],
     "--wait-s must be a finite number of seconds in [0, 600], got nan"),
]
# One team-size bound (swarm_agent/core/limits.py) for every command that puts robots on the
# bus; the in-process simulator, whose robots have no key, takes up to MAX_SIM_ROBOTS (and
# refuses a run whose memory estimate does not fit).
BOUND = "--robots must be an integer in [2, 10000]"
SIM_BOUND = "--robots must be an integer in [2, 1000000]"
BOUND_CASES = [
    (["swarm", "sim", "S2", "--robots", "1000001", "--out", "{run}"], SIM_BOUND),
    (["swarm", "run", "S2", "--robots", "10001", "--out", "{run}"], BOUND),
    (["world-sim", "--scenario", "S2", "--robots", "10001"], BOUND),
    (["swarm-agent", "--id", "0", "--robots", "10001"], BOUND),
    (["swarm", "sim", "S2", "--robots", "1", "--out", "{run}"], SIM_BOUND),
    (["swarm", "run", "S2", "--robots", "1", "--out", "{run}"], BOUND),
    (["world-sim", "--scenario", "S2", "--robots", "1"], BOUND),
    (["swarm-agent", "--id", "0", "--robots", "1"], BOUND),
]


@pytest.fixture
def busy_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


# The fast tier takes one case of each kind (each is a fresh interpreter, seconds apiece).
_FAST_ONE_LINE = {0, 1, 2, 3, 6, 8, 9, 11, 12, 15}
def _case_id(i, argv):
    args = [a for a in argv if a not in ("--out", "{run}")]
    return f"{i:02d} " + " ".join(args[:2] + args[-2:])


ALL_ONE_LINE = [pytest.param(*c, id=_case_id(i, c[0]),
                             marks=() if i in _FAST_ONE_LINE else pytest.mark.slow)
                for i, c in enumerate(ONE_LINE_CASES + BOUND_CASES)]


@pytest.mark.parametrize(("argv", "words"), ALL_ONE_LINE)
def test_cli_error_is_one_line_that_says_what_is_allowed(tmp_path, busy_port, argv, words):
    (tmp_path / "afile").write_text("not a directory")
    (tmp_path / "empty").mkdir()
    subs = {"{d}": str(tmp_path), "{run}": str(tmp_path / "run"), "{busy}": str(busy_port)}

    def sub(text):
        for k, v in subs.items():
            text = text.replace(k, v)
        return text

    done = _run([str(BIN / argv[0]), *map(sub, argv[1:])])
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr  # no usage block, no traceback
    assert sub(words) in lines[0], lines[0]
    assert "negative" not in lines[0]  # "negative timeout" was the old word for nan
    assert not (tmp_path / "run" / "summary.json").exists()
