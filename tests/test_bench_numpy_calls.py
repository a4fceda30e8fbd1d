"""The numpy-call probe of the team step: exact counts, unchanged outputs, nothing left patched.

Real processes; the probe's times are printed, never asserted.
"""

import json
import subprocess
import sys

CHECK = r"""
import json, numpy
from swarm_agent.bench.numpy_calls import count
from swarm_agent.core import controller, fuzzy, records, sanitize, xp_numpy
from swarm_agent.core import ControllerParams, RobotParams, get_scenario
from swarm_agent.rulebase_io import load_rulebase
from world_sim.engine import simulate
def run():
    log = simulate(get_scenario("S1"), robots=4, duration=1.0, dt=0.05, seed=1,
                   params=ControllerParams(), robot=RobotParams(), rulebase=load_rulebase())
    return log.wheels.tobytes() + log.lam2.tobytes()
before, first = controller.kernel, run()
rep = count(robots=3, duration=1.0)
import sys
assert xp_numpy.np is numpy and sys.modules["numpy"] is numpy
assert not any(hasattr(m, "np") for m in (sanitize, records, fuzzy))  # numpy imported where used
assert xp_numpy.where is numpy.where
assert controller.kernel is before
assert run() == first  # the numpy host steps as before the count
print(json.dumps(rep))
"""


def test_counts_are_exact_and_the_outputs_unchanged(tmp_path):
    out = tmp_path / "calls.json"
    res = subprocess.run([sys.executable, "-m", "swarm_agent.bench.numpy_calls", "--robots", "4",
                          "--duration", "1", "--json", str(out)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert "outputs equal to an unprobed run" in res.stdout
    rep = json.loads(out.read_text())
    assert rep["steps"] == 21
    assert rep["same_outputs"] is True
    assert rep["calls_per_step"] > 100  # the step is hundreds of calls, each one booked
    assert abs(sum(rep["by_kind"].values()) - rep["calls_per_step"]) < 1e-9
    assert abs(sum(rep["by_function"].values()) - rep["calls_per_step"]) < 1e-9
    assert rep["by_function"]["kernel_tasks.task2"] > 10
    assert set(rep["by_kind"]) == set(rep["us_by_kind"])


def test_nothing_stays_patched_after_a_count():
    res = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.splitlines()[-1])["same_outputs"] is True


def test_bad_arguments_are_one_line():
    res = subprocess.run([sys.executable, "-m", "swarm_agent.bench.numpy_calls", "--robots", "1"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "--robots must be at least 2" in res.stderr
    assert "Traceback" not in res.stderr
