"""An agent process without numpy: its imports, its step and a running agent (issue 31).

The agent steps one robot on Python floats, so numpy (15 MiB of resident memory and a third
of the start-up, docs/benchmarks.md) stays out of its process: a fresh interpreter imports
the agent's modules, loads the shipped rule base and steps, and a real team's agent
processes are checked through ``/proc/PID/maps``. The slow test installs the package
without extras into a fresh venv, as a robot's computer does, and runs its agents.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarm_agent.bench.agent_cost import measure

ROOT = Path(__file__).resolve().parents[1]

#: Modules a robot's agent process must not load (numpy; the extras' packages).
NOT_IN_AN_AGENT = {"numpy", "scipy", "matplotlib", "numba", "typer", "rich", "pydantic"}

STEP = r"""
import json, math, sys
import swarm_agent.cli.agent_cmd, swarm_agent.agent.node
from swarm_agent.core import ControllerParams, RobotParams, control_step_one, get_scenario
from swarm_agent.core import shape_state
from swarm_agent.rulebase_io import load_rulebase
rb, robot = load_rulebase(), RobotParams()
shape = shape_state(get_scenario("S2").schedule, 1.0)
out = []
for q, wheels in (((0.3, -0.2, 0.4), (0.1, -0.1)), ((math.nan, 0.0, 0.0), (0.0, 0.0)),
                  ((50.0, 50.0, 3.0), (9e9, -9e9))):
    o = control_step_one(q, wheels, 0.5, ((1.0, 0.5, 0.0), 1.0), None, (0.4, -0.1), shape,
                         params=ControllerParams(), robot=robot, rulebase=rb)
    out.append([o.wl, o.wr, bool(o.invalid)])
print(json.dumps({"loaded": sorted({m.split(".")[0] for m in sys.modules} & set(NOT)),
                  "wheels": out, "limit": robot.wheel_max_speed}))
"""


def test_the_agents_modules_load_and_step_without_numpy():
    done = subprocess.run([sys.executable, "-c", f"NOT = {sorted(NOT_IN_AN_AGENT)!r}\n" + STEP],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    rep = json.loads(done.stdout.splitlines()[-1])
    assert rep["loaded"] == []
    (wl, wr, bad), (sl, sr, nan_bad), (fl, fr, _) = rep["wheels"]
    assert not bad
    assert (wl, wr) != (0.0, 0.0)
    assert nan_bad
    assert (sl, sr) == (0.0, 0.0)
    assert max(abs(v) for v in (wl, wr, fl, fr)) <= rep["limit"]  # never above saturation


def test_the_float_tables_give_the_numpy_tables_sums(random_rulebase):
    """Both layouts of the float host's columns (18, and 6 for one gain) against tables()."""
    import numpy as np

    from swarm_agent.core import xp_float
    from swarm_agent.rulebase_io import load_rulebase

    rng = np.random.default_rng(31)
    shipped = load_rulebase()
    for rb, width in ((random_rulebase, 18), (shipped, 6)):
        pair = rb.tables().pair
        for il in range(3):
            for ir in range(3):
                ca, cb = rb._float_tables.pair[il][ir]
                assert (len(ca), len(cb)) == (width, width)
                m = tuple(rng.uniform(0.0, 1.0, 12).tolist())
                de = tuple(rng.uniform(0.0, 1.0, 4).tolist())
                got = xp_float.rule_sums(m, de, rb._float_tables.pair, il, ir)
                w = [m[s + a] * m[s + 2 + b] * m[s + 4 + c] * de[j] for s in (0, 6)
                     for a in (0, 1) for b in (0, 1) for c in (0, 1) for j in range(4)]
                np.testing.assert_allclose(got, np.array(w) @ pair[il, ir], rtol=1e-12,
                                           atol=1e-14)


def test_a_running_agent_maps_no_numpy_and_commands_at_its_rate():
    """A real real-time team (router, shape server, world-sim, 2 agents and 1 bare session)."""
    rep = measure([sys.executable], per_python=2, warmup=1.0, window=3.0, restarts=1, bare=1)
    assert rep["robots"] == 3
    agents = rep["installs"][sys.executable]
    assert agents["numpy_mapped"] == [False, False]
    assert all(8.0 <= r <= 11.0 for r in agents["commands_per_s"]), agents
    assert len(agents["restart_first_cmd_s"]) == 1
    bare = rep["installs"]["bare"]  # the transport's floor: its robot commands at 10 Hz too
    assert 8.0 <= bare["commands_per_s"][0] <= 11.0, bare
    assert bare["cpu_pct"][0] > 0.0
    assert bare["restart_first_cmd_s"] == []


@pytest.mark.slow
def test_the_slim_install_runs_an_agent_without_numpy(tmp_path):
    """``pip install .`` without extras into a fresh venv; its agents drive a real team.

    The peak resident set is bounded loosely (numpy alone would add about 15 MB to the
    35 MB measured in docs/benchmarks.md), so that numpy or an extra coming back fails here
    on any machine.
    """
    venv = tmp_path / "slim"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = str(venv / "bin" / "python")
    subprocess.run([py, "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt"),
                    str(ROOT)], check=True, timeout=1200, cwd=tmp_path)
    found = subprocess.run([py, "-c", "import swarm_agent; print(swarm_agent.__file__)"],
                           capture_output=True, text=True, check=True, timeout=60, cwd=tmp_path)
    assert str(venv) in found.stdout  # the installed copy, not this tree
    rep = measure([py], per_python=2, warmup=2.0, window=5.0, restarts=1)
    agents = rep["installs"][py]
    assert agents["numpy_mapped"] == [False, False]
    assert all(8.0 <= r <= 11.0 for r in agents["commands_per_s"]), agents
    assert max(agents["peak_rss_mb"]) < 42.0, agents


@pytest.mark.parametrize("bad", [None, 5, "abc", [[1.0, 2.0]], "one string row", "nan", "nested"])
def test_a_bad_rule_base_file_is_one_clear_error(bad, tmp_path):
    """JSON coefficients are read without numpy: a wrong shape or value is a ValueError."""
    from swarm_agent.rulebase_io import _SHIPPED, load_rulebase

    data = json.loads(_SHIPPED.read_text())
    good = data["lambda2"]["coefficients"]
    if bad == "one string row":
        bad = [[["x", 0, 0, 0, 0, 0], *good[0][1:]], *good[1:]]
    elif bad == "nan":
        bad = [[[float("nan"), *good[0][0][1:]], *good[0][1:]], *good[1:]]
    elif bad == "nested":
        bad = [[[[0.0]] * 6, *good[0][1:]], *good[1:]]
    data["lambda2"]["coefficients"] = bad
    path = tmp_path / "rb.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"cannot load fuzzy rule base from .*(shape|finite|float)"):
        load_rulebase(path)
