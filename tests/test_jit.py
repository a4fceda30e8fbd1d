"""The float entry point and the optional compiled back-end.

* ``control_step_one`` (the agent's hot path, floats in and out) is ``control_step`` for one
  robot, and turns any bad input into a stop flagged invalid.
* ``SWARM_JIT=1`` runs a team through the numba-compiled step (the same text); it must agree with
  the generic reference controller as the numpy back-end does, and keep every wheel finite
  and under the limit whatever the input. numba is the optional ``jit`` extra (in the test
  extra, so CI runs these).
"""

import math
import os
import subprocess
import sys
import zlib

import numpy as np
import pytest
from oracle.reference import reference_control_step
from test_kernel import _assert_agree, _random_case

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    control_step,
    control_step_one,
    get_scenario,
    jit,
    shape_state,
)
from swarm_agent.core.params import controller_preset
from world_sim.engine import simulate

ROBOT = RobotParams()


def test_float_entry_point_is_control_step_for_one_robot(random_rulebase):
    rng = np.random.default_rng(11)
    params = ControllerParams()
    for _ in range(6):
        inp, shape = _random_case(rng, 6)
        ref = control_step(inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase)
        for i in range(6):
            o = control_step_one(
                inp.q[i], inp.wheels[i], inp.phi[i],
                (inp.q_prev[i], inp.phi_prev[i]) if inp.prev_valid[i] else None,
                (inp.q_next[i], inp.phi_next[i]) if inp.next_valid[i] else None,
                None if np.isnan(inp.obstacle[i, 0]) else inp.obstacle[i], shape,
                params=params, robot=ROBOT, rulebase=random_rulebase)
            np.testing.assert_allclose([o.wl, o.wr], ref[0][i], rtol=0, atol=1e-12)
            np.testing.assert_allclose(o.lam2, ref[1].lam2[i], rtol=0, atol=1e-12)
            np.testing.assert_allclose(o.qd, ref[1].q_d[i], rtol=0, atol=1e-12)
            assert o.task1_active == ref[1].task1_active[i]


@pytest.mark.parametrize("bad", [
    {"q": (math.nan, 0.0, 0.0)}, {"q": None}, {"q": ("x", 1.0, 2.0)}, {"q": (1.0, 2.0)},
    {"phi": math.inf}, {"phi": "north"}, {"wheels": (math.nan, 1e308)},
])
def test_float_entry_point_turns_bad_input_into_a_stop(bad, random_rulebase):
    shape = shape_state(get_scenario("S2").schedule, 10.0)
    args = {"q": (9.0, 0.1, 1.5), "wheels": (0.1, 0.1), "phi": 0.0}
    args.update(bad)
    o = control_step_one(args["q"], args["wheels"], args["phi"], ((8.0, -2.0, 1.2), -0.3),
                         ((8.0, 2.0, 1.8), float("nan")), ("a", 1), shape,
                         params=ControllerParams(), robot=ROBOT, rulebase=random_rulebase)
    assert math.isfinite(o.wl)
    assert math.isfinite(o.wr)
    assert abs(o.wl) <= ROBOT.wheel_max_speed
    assert abs(o.wr) <= ROBOT.wheel_max_speed
    if "wheels" in bad:  # bad wheel readings are read as zero: the step itself is valid
        assert not o.invalid
    else:
        assert o.invalid
        assert o.wl == 0.0
        assert o.wr == 0.0


# ----------------------------------------------------------------- the compiled back-end
numba_present = pytest.mark.skipif(not jit.available(), reason="numba (the 'jit' extra) is not installed")


@pytest.fixture
def use_jit(monkeypatch):
    monkeypatch.setenv("SWARM_JIT", "1")


def test_swarm_jit_values_are_checked(monkeypatch):
    monkeypatch.setenv("SWARM_JIT", "maybe")
    with pytest.raises(ValueError, match="SWARM_JIT must be 0 or 1"):
        jit.enabled(True)
    monkeypatch.setenv("SWARM_JIT", "0")
    assert not jit.enabled(True)
    monkeypatch.delenv("SWARM_JIT")
    assert not jit.enabled(False)


@numba_present
@pytest.mark.parametrize("gains", ["fuzzy", "fixed", "oracle"])
@pytest.mark.parametrize("composition", ["paper", "soft", "position_first"])
@pytest.mark.parametrize("heading", ["axis", "bearing"])
def test_compiled_team_agrees_with_the_reference(gains, composition, heading, random_rulebase,
                                                  use_jit):
    rng = np.random.default_rng(zlib.crc32(f"jit-{gains}-{composition}-{heading}".encode()))
    params = ControllerParams(gains=gains, composition=composition, heading_mode=heading)
    rb = random_rulebase if gains == "fuzzy" else None
    active = 0
    for _ in range(8):
        inp, shape = _random_case(rng, 16)
        ref = reference_control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb)
        _assert_agree(control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb), ref)
        active += int(ref[1].task1_active.sum())
    assert active > 10


@numba_present
@pytest.mark.parametrize("controller", ["default", "paper"])
@pytest.mark.parametrize("gains", ["fuzzy", "fixed", "oracle"])
def test_compiled_team_agrees_with_the_numpy_team(controller, gains, random_rulebase,
                                                   monkeypatch):
    # the same text on numpy columns and compiled: per step, to 1e-10, every output
    rng = np.random.default_rng(zlib.crc32(f"hosts-{controller}-{gains}".encode()))
    params = controller_preset(controller, gains=gains)
    rb = random_rulebase if gains == "fuzzy" else None
    for _ in range(8):
        inp, shape = _random_case(rng, 16)
        monkeypatch.setenv("SWARM_JIT", "0")
        numpy_step = control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb)
        monkeypatch.setenv("SWARM_JIT", "1")
        _assert_agree(control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb),
                      numpy_step)


@numba_present
def test_parallel_team_is_the_serial_one_bit_for_bit(monkeypatch, random_rulebase, use_jit):
    """Teams of PARALLEL_MIN robots or more run in slices over threads, same bits."""
    rng = np.random.default_rng(21)
    params = controller_preset("paper")
    for p in (ControllerParams(), params):
        inp, shape = _random_case(rng, 64)
        monkeypatch.setattr(jit, "PARALLEL_MIN", 10**9)
        serial = control_step(inp, shape, params=p, robot=ROBOT, rulebase=random_rulebase)
        monkeypatch.setattr(jit, "PARALLEL_MIN", 1)
        par = control_step(inp, shape, params=p, robot=ROBOT, rulebase=random_rulebase)
        if jit.threads() > 1:
            assert jit.pool.cache_info().currsize == 1  # the threads ran
        for a, b in zip([serial[0], *serial[1]], [par[0], *par[1]], strict=True):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes()


@numba_present
def test_compiled_team_stops_robots_on_bad_input(random_rulebase, use_jit):
    rng = np.random.default_rng(4)
    inp, shape = _random_case(rng, 8)
    q = inp.q.copy()
    q[1, 0] = np.nan
    q[2, 2] = np.inf
    wheels = inp.wheels.copy()
    wheels[3] = [np.nan, 1e300]
    ob = inp.obstacle.copy()
    ob[4] = [np.inf, 0.0]
    inp = inp._replace(q=q, wheels=wheels, obstacle=ob)
    w, d = control_step(inp, shape, params=ControllerParams(), robot=ROBOT, rulebase=random_rulebase)
    assert d.invalid[1]
    assert d.invalid[2]
    assert not d.invalid[0]
    np.testing.assert_array_equal(w[1:3], 0.0)
    assert np.isfinite(w).all()
    assert np.abs(w).max() <= ROBOT.wheel_max_speed
    # a shape whose exponent overflows |cos phi|^m, and a non-finite one: still no bad wheel
    for s in (shape._replace(m=1e6), shape._replace(a=math.nan)):
        w, d = control_step(inp, s, params=ControllerParams(), robot=ROBOT, rulebase=random_rulebase)
        assert np.isfinite(w).all()
        assert np.abs(w).max() <= ROBOT.wheel_max_speed


@numba_present
def test_compiled_simulation_follows_the_numpy_one(monkeypatch):
    from swarm_agent.rulebase_io import load_rulebase

    kw = dict(robots=21, duration=20.0, dt=0.05, seed=0, params=ControllerParams(),
              robot=ROBOT, rulebase=load_rulebase())
    monkeypatch.setenv("SWARM_JIT", "0")
    ref = simulate(get_scenario("S2"), **kw)
    monkeypatch.setenv("SWARM_JIT", "1")
    fast = simulate(get_scenario("S2"), **kw)
    assert np.abs(fast.q - ref.q).max() < 1e-9
    np.testing.assert_array_equal(fast.saturated, ref.saturated)


def test_one_robot_never_goes_through_the_compiled_team(monkeypatch, random_rulebase):
    """The agent's path stays pure Python (numba costs ~65 MB per process)."""
    monkeypatch.setenv("SWARM_JIT", "1")
    calls = []
    monkeypatch.setattr(jit, "team_step", lambda *a, **k: calls.append(1))
    inp, shape = _random_case(np.random.default_rng(1), 4)
    one = ControlInput(*(np.asarray(f)[:1] for f in inp))
    control_step(one, shape, params=ControllerParams(), robot=ROBOT, rulebase=random_rulebase)
    assert calls == []


def test_a_rule_base_the_compiled_kernel_cannot_take_runs_on_numpy(monkeypatch):
    from swarm_agent.core.fuzzy import FuzzySystem, RuleBase

    rng = np.random.default_rng(2)
    odd = RuleBase(  # two wheel universes: no shared 64 x 36 table
        lambda2=FuzzySystem(error_universe=(1.0, 1.0, 1.0), wheel_universe=2.2,
                            coefficients=rng.uniform(0, 1, (128, 3, 6))),
        lambda3=FuzzySystem(error_universe=(1.0, 1.0, 1.0), wheel_universe=1.0,
                            coefficients=rng.uniform(0, 1, (128, 3, 6))), meta={})
    assert not jit.supports(odd)
    monkeypatch.setenv("SWARM_JIT", "1")
    inp, shape = _random_case(rng, 5)
    w, d = control_step(inp, shape, params=ControllerParams(), robot=ROBOT, rulebase=odd)
    ref = reference_control_step(inp, shape, params=ControllerParams(), robot=ROBOT, rulebase=odd)
    _assert_agree((w, d), ref)


@pytest.mark.slow  # tens of seconds on 2 cores: the slow tier (CI runs it)
@numba_present
def test_compiled_kernel_is_cached_and_loaded_by_a_new_process(tmp_path):
    """The first process compiles into NUMBA_CACHE_DIR, the second loads it; same answers."""
    probe = (
        "import os, numpy as np\n"
        "os.environ['SWARM_JIT'] = '1'\n"
        "from swarm_agent.core import ControllerParams, RobotParams, get_scenario\n"
        "from swarm_agent.rulebase_io import load_rulebase\n"
        "from world_sim.engine import simulate\n"
        "log = simulate(get_scenario('S2'), robots=5, duration=1.0, dt=0.05, seed=0,\n"
        "               params=ControllerParams(), robot=RobotParams(), rulebase=load_rulebase())\n"
        "print(repr(float(np.abs(log.q).sum())))\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    outs = [subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True,
                           timeout=300) for _ in range(2)]
    for o in outs:
        assert o.returncode == 0, o.stderr[-2000:]
    assert outs[0].stdout == outs[1].stdout
    assert any(tmp_path.rglob("*.nbc"))  # the cache was written where it was told



_CACHE_PROBE = """
import sys, numpy as np
sys.path[:0] = [sys.argv[1], sys.argv[2]]
import kernel_golden as kg
import swarm_agent
assert swarm_agent.__file__.startswith(sys.argv[1]), swarm_agent.__file__
for host in ("jit", "team"):
    o = kg.outputs((host,))
    print(host, repr(float(np.nansum(np.abs(o["default-identified/" + host + "/0/floats"])))))
"""


@pytest.mark.slow
@pytest.mark.parametrize("where", ["__pycache__", "NUMBA_CACHE_DIR"])
def test_an_edit_of_one_piece_of_the_step_reaches_the_cached_compiled_team(tmp_path, where):
    """An edit of deadlock.py alone recompiles the kernel and the loops that inline it.

    numba keys its cache on each function's own file (jit.refresh_cache keeps it honest),
    in the source's ``__pycache__`` or under ``NUMBA_CACHE_DIR`` where that is set.
    """
    import shutil
    from pathlib import Path

    if not jit.available():
        pytest.skip("numba is not installed")
    root = Path(__file__).resolve().parents[1]
    for pkg in ("swarm_agent", "world_sim", "shape_server"):
        shutil.copytree(root / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    if where == "NUMBA_CACHE_DIR":
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")

    def run() -> dict[str, float]:
        done = subprocess.run([sys.executable, "-c", _CACHE_PROBE, str(tmp_path), str(root / "tests")],
                              capture_output=True, text=True, timeout=900, check=True, cwd=tmp_path,
                              env=env)
        return {w[0]: float(w[1]) for w in (line.split() for line in done.stdout.splitlines())}

    before = run()  # compiles into the copy's __pycache__
    assert math.isclose(before["jit"], before["team"], rel_tol=1e-12)
    src = tmp_path / "swarm_agent" / "core" / "deadlock.py"
    text = src.read_text()
    assert "\nESCAPE = 0.5" in text
    src.write_text(text.replace("\nESCAPE = 0.5", "\nESCAPE = 1.5"))
    after = run()  # the kernel's own file is unchanged: numba alone would load the old code
    assert after["team"] != before["team"]  # the edit changes the law (numpy team, no cache)
    assert math.isclose(after["jit"], after["team"], rel_tol=1e-12)
    if where == "NUMBA_CACHE_DIR":  # the cache was there, not beside the sources
        assert list((tmp_path / "numba-cache").rglob("kernel.*.nbi"))
        assert not list((tmp_path / "swarm_agent").rglob("*.nbi"))
