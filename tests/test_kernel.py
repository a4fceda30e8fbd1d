"""The closed-form kernel against the generic reference controller, and the fast helpers.

``control_step`` (closed-form 2x2/3x3 algebra, Python floats for one robot, numpy columns for a
team) must agree with ``reference_control_step`` (batched ``np.linalg.pinv`` and 3x3
projectors) to rounding on random configurations, shapes and gain modes.
"""

import zlib

import numpy as np
import pytest
from oracle.reference import reference_control_step

from swarm_agent.bench.suite import check, recorded
from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    ShapeSchedule,
    control_step,
    shape_state,
    slot_angles,
    xp_float,
)

ROBOT = RobotParams()
FLOATS = ("q_d", "sigma2_err", "sigma3_err", "lam2", "lam3", "contrib", "raw_peak")
FLAGS = ("task1_active", "saturated", "invalid")


def _random_case(rng, n):
    """A team spread around a moving, rotating, star-shaped superellipse, with close obstacles."""
    sched = ShapeSchedule(a_i=rng.uniform(3, 9), a_f=rng.uniform(3, 9), b_i=rng.uniform(3, 9),
                          b_f=rng.uniform(3, 9), m_i=rng.uniform(0.2, 3), m_f=rng.uniform(0.2, 3),
                          star_offset_i=rng.uniform(-1, 1), star_offset_f=rng.uniform(-1, 1),
                          star_lobes=int(rng.integers(0, 6)), tau=rng.uniform(5, 60),
                          center_vx=rng.uniform(-0.3, 0.3), center_vy=rng.uniform(-0.3, 0.3),
                          rotation=rng.uniform(-3, 3), rotation_rate=rng.uniform(-0.2, 0.2),
                          profile=str(rng.choice(["exp", "linear", "step"])))
    shape = shape_state(sched, rng.uniform(0, 40))
    phi = slot_angles(n)
    q = np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    q[: n // 4, :2] = rng.uniform(-0.1, 0.1, (n // 4, 2))  # a few near the centre/slots
    near = q[:, :2] + rng.uniform(-1.0, 1.0, (n, 2))
    obstacle = np.where(rng.random((n, 1)) < 0.7, near, np.nan)
    prev, nxt = (np.arange(n) - 1) % n, (np.arange(n) + 1) % n
    inp = ControlInput(q=q, wheels=rng.uniform(-2.2, 2.2, (n, 2)), phi=phi, q_prev=q[prev],
                       phi_prev=phi[prev], prev_valid=rng.random(n) < 0.8, q_next=q[nxt],
                       phi_next=phi[nxt], next_valid=rng.random(n) < 0.8, obstacle=obstacle)
    return inp, shape


def _assert_agree(fast, ref, i=None, *, atol=1e-10):
    (w, d), (wr, dr) = fast, ref
    sel = slice(None) if i is None else slice(i, i + 1)
    np.testing.assert_allclose(w, wr[sel], rtol=0, atol=atol, err_msg="wheels")
    for name in FLOATS:
        np.testing.assert_allclose(getattr(d, name), getattr(dr, name)[sel], rtol=0, atol=atol,
                                   err_msg=name)
    for name in FLAGS:
        np.testing.assert_array_equal(getattr(d, name), getattr(dr, name)[sel], err_msg=name)


@pytest.mark.parametrize("gains", ["fuzzy", "fixed", "oracle"])
@pytest.mark.parametrize("composition", ["paper", "soft", "position_first"])
@pytest.mark.parametrize("heading", ["axis", "bearing"])
@pytest.mark.parametrize("bound", [True, False])
def test_kernel_agrees_with_the_reference(gains, composition, heading, bound, random_rulebase):
    rng = np.random.default_rng(zlib.crc32(f"{gains}-{composition}-{heading}".encode()))
    params = ControllerParams(gains=gains, composition=composition, heading_mode=heading,
                              gain_bound=bound)
    rb = random_rulebase if gains == "fuzzy" else None
    active = saturated = 0
    for _ in range(12):
        inp, shape = _random_case(rng, 16)
        ref = reference_control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb)
        _assert_agree(control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb), ref)
        for i in range(0, 16, 3):  # one robot: the Python-float path
            one = ControlInput(*(np.asarray(f)[i:i + 1] for f in inp))
            _assert_agree(control_step(one, shape, params=params, robot=ROBOT, rulebase=rb), ref, i)
        active += int(ref[1].task1_active.sum())
        saturated += int(ref[1].saturated.sum())
    assert active > 20  # the cases exercise task 1 ...
    if gains != "oracle" and not bound:
        assert saturated > 0  # ... and the saturation guard (the oracle and the bound keep below it)


def test_kernel_agrees_without_neighbours_and_with_bad_input(random_rulebase):
    rng = np.random.default_rng(3)
    params = ControllerParams()
    inp, shape = _random_case(rng, 8)
    q = inp.q.copy()
    q[1, 0] = np.nan
    q_prev = inp.q_prev.copy()
    q_prev[2, 2] = np.inf
    inp = inp._replace(q=q, q_prev=q_prev, prev_valid=np.zeros(8, bool),
                       next_valid=np.arange(8) % 2 == 0)
    ref = reference_control_step(inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase)
    fast = control_step(inp, shape, params=params, robot=ROBOT, rulebase=random_rulebase)
    assert fast[1].invalid[1]
    assert not fast[1].invalid[0]
    np.testing.assert_array_equal(fast[0][1], 0.0)
    keep = np.arange(8) != 1  # robot 1's diagnostics are those of a zeroed pose in both
    _assert_agree((fast[0][keep], fast[1]._replace(**{k: getattr(fast[1], k)[keep] for k in FLOATS + FLAGS})),
                  (ref[0][keep], ref[1]._replace(**{k: getattr(ref[1], k)[keep] for k in FLOATS + FLAGS})))
    for i in (0, 2, 3):
        one = ControlInput(*(np.asarray(f)[i:i + 1] for f in inp))
        _assert_agree(control_step(one, shape, params=params, robot=ROBOT,
                                   rulebase=random_rulebase), ref, i)


def test_fast_fuzzy_evaluators_agree_with_evaluate(random_rulebase):
    rng = np.random.default_rng(5)
    n = 300  # more than one row block of the product
    errors = rng.uniform(-4.0, 4.0, (n, 3))  # beyond the universes too
    wheels = rng.uniform(-3.0, 3.0, (n, 2))
    wheels[:10] = [[-2.2, 2.2 / 3]] * 10  # on set peaks
    l2, l3 = random_rulebase.lambda2.evaluate(errors, wheels), random_rulebase.lambda3.evaluate(
        errors[::-1], wheels)
    for i in range(0, n, 11):
        a, b = xp_float.fuzzy(random_rulebase, tuple(errors[i].tolist()),
                              tuple(errors[n - 1 - i].tolist()), *wheels[i].tolist())
        np.testing.assert_allclose(a, l2[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b, l3[i], rtol=0, atol=1e-12)


def test_regression_guard_flags_only_gross_regressions():
    ref = recorded()  # the figures docs/data/bench-baseline.json records for --quick
    assert {"controller_step_us", "sim_rtf_21", "sim_rtf_1000"} <= set(ref)
    ok = {k: v * (2.5 if not k.startswith("sim_rtf") else 1 / 2.5) for k, v in ref.items()}
    assert check(ok, ref) == []
    slow = dict(ok, controller_step_us=ref["controller_step_us"] * 3.5)
    low = dict(ok, sim_rtf_21=ref["sim_rtf_21"] / 3.5)
    assert [m.split(":")[0] for m in check(slow, ref)] == ["controller_step_us"]
    assert [m.split(":")[0] for m in check(low, ref)] == ["sim_rtf_21"]


@pytest.mark.slow  # tens of seconds on 2 cores: the slow tier (CI runs it)
def test_swarm_bench_quick_writes_json_and_the_guard_fails_on_a_regression(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    # A baseline 1000x better than anything this code can do: the guard must fail (exit 1),
    # after printing the table and writing the JSON.
    base = tmp_path / "baseline.json"
    base.write_text('{"quick": {"controller_step_us": 0.001, "sim_rtf_21": 1e6}}\n')
    out = tmp_path / "bench.json"
    swarm = str(Path(sys.executable).parent / "swarm")
    cmd = [swarm, "bench", "--quick", "--json", str(out), "--baseline", str(base)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 1, proc.stderr
    assert "controller_step_us" in proc.stderr
    assert "sim_rtf_21" in proc.stderr
    res = json.loads(out.read_text())
    for key in ("controller_step_us", "sim_rtf_21", "sim_rtf_100", "sim_rtf_1000"):
        assert res[key] > 0.0
        assert len(res[f"{key}_spread"]) == 2
    assert res["machine"]["cores"] >= 1
    # The same run against its own figures passes.
    base.write_text(json.dumps({"quick": {k: res[k] for k in ("controller_step_us",
                                                               "sim_rtf_21")}}))
    assert check(res, recorded(base)) == []
    if "sim_rtf_21_jit" in res:  # numba installed: the compiled figures and its start-up
        assert res["sim_rtf_21_jit"] > 0.0
        assert res["jit_compile_s"] > 0.0
        assert res["jit_load_s"] > 0.0


@pytest.mark.parametrize(("args", "words"), [
    (["--agents", "x"], "comma-separated list"), (["--agents", "1"], "team sizes"),
    (["--duration", "0"], "--duration"), (["--repeats", "0"], "--repeats"),
])
def test_swarm_bench_rejects_bad_options(args, words):
    import subprocess
    import sys
    from pathlib import Path

    swarm = str(Path(sys.executable).parent / "swarm")
    proc = subprocess.run([swarm, "bench", *args], capture_output=True, text=True, timeout=60,
                          check=False)
    assert proc.returncode == 2
    assert words in proc.stderr

