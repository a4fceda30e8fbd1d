"""The compiled world step (world_sim/step_compiled.py) records what the world step records.

With ``SWARM_JIT=1`` and an all-``ideal`` team, the in-process simulator runs sense,
control and apply as one compiled call a step. Its log must equal, bit for bit, the one
of the three-call world step with the same compiled kernel (``team_step``): every field,
every sample, with bad start poses, touching robots, a stopped backend, a large team's
k-d tree and the threaded slices. Where it does not apply, the engine says so by not
using it.
"""

import dataclasses

import numpy as np
import pytest

from swarm_agent.bench.suite import scaled_s2
from swarm_agent.core import ControllerParams, RobotParams, get_scenario, jit
from swarm_agent.rulebase_io import load_rulebase
from world_sim import engine, jit_world
from world_sim.backends import BackendTeam, parse_backends
from world_sim.engine import initial_poses, simulate
from world_sim.step_compiled import CompiledWorldStep

pytestmark = pytest.mark.skipif(not jit.available(), reason="numba (the 'jit' extra) is not installed")

ROBOT = RobotParams()


@pytest.fixture(scope="module")
def rulebase():
    return load_rulebase()


def _differing(a, b) -> list[str]:
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if x is None or y is None or not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                out.append(f.name)
        elif x != y:
            out.append(f.name)
    return out


_REAL_MAYBE = CompiledWorldStep.maybe.__func__


def _spy_on_maybe(monkeypatch) -> list[bool]:
    """Whether the engine got a compiled world step, one entry per run that asked."""
    used: list[bool] = []

    def spy(cls, *a, **k):
        out = _REAL_MAYBE(cls, *a, **k)
        used.append(out is not None)
        return out

    monkeypatch.setattr(CompiledWorldStep, "maybe", classmethod(spy))
    return used


def _without_compiled_step(monkeypatch):
    monkeypatch.setattr(CompiledWorldStep, "maybe", classmethod(lambda cls, *a, **k: None))


def _both(monkeypatch, scenario, **kw):
    """The run through the three-call world step, then through the compiled one."""
    monkeypatch.setenv("SWARM_JIT", "1")
    _without_compiled_step(monkeypatch)
    with np.errstate(invalid="ignore"):  # numpy moves a robot with an infinite heading to NaN
        ref = simulate(scenario, **kw)
    used = _spy_on_maybe(monkeypatch)
    fused = simulate(scenario, **kw)
    assert used == [True], "the compiled world step was not used"
    return ref, fused


@pytest.mark.parametrize("name", ["S1", "S2", "S3", "S4"])
def test_compiled_world_step_logs_what_the_world_step_logs(monkeypatch, rulebase, name):
    kw = dict(robots=21, duration=6.0, dt=0.05, seed=0, params=ControllerParams(), robot=ROBOT,
              rulebase=rulebase)
    ref, fused = _both(monkeypatch, get_scenario(name), **kw)
    assert _differing(ref, fused) == []


def test_the_position_first_composition_runs_compiled_and_logs_the_same(monkeypatch, rulebase):
    """``position_first`` is in the one kernel text: the compiled world step runs it too."""
    kw = dict(robots=21, duration=6.0, dt=0.05, seed=0, robot=ROBOT, rulebase=rulebase,
              params=ControllerParams(composition="position_first"))
    ref, fused = _both(monkeypatch, get_scenario("S2"), **kw)
    assert _differing(ref, fused) == []


@pytest.mark.parametrize("gains", ["fuzzy", "fixed"])
def test_bad_start_poses_and_touching_robots_log_the_same(monkeypatch, rulebase, gains):
    sc = get_scenario("S2")
    q0 = initial_poses(sc, 21, seed=0, robot=ROBOT)
    q0[3, 0] = np.nan
    q0[7, 2] = np.inf
    q0[8, :2] = q0[9, :2] + 0.05  # two robots in contact from the start
    kw = dict(robots=21, duration=2.0, dt=0.05, seed=0, params=ControllerParams(gains=gains),
              robot=ROBOT, rulebase=rulebase, q0=q0)
    ref, fused = _both(monkeypatch, sc, **kw)
    assert _differing(ref, fused) == []
    assert (8, 9) in fused.overlap_pairs
    w = fused.wheels
    assert np.isfinite(w).all()
    assert np.abs(w).max() <= ROBOT.wheel_max_speed
    np.testing.assert_array_equal(w[:, 3], 0.0)  # a robot whose own pose is NaN stops


@pytest.mark.parametrize("n", [300, 1200])
def test_large_teams_log_the_same(monkeypatch, rulebase, n):
    """A k-d tree senses above 256 robots; from 1000 the team runs in one slice per core."""
    kw = dict(robots=n, duration=1.0, dt=0.05, seed=0, params=ControllerParams(), robot=ROBOT,
              rulebase=rulebase)
    ref, fused = _both(monkeypatch, scaled_s2(n, ROBOT), **kw)
    assert _differing(ref, fused) == []


def test_a_stopped_backend_holds_its_robots_and_counts_nothing(monkeypatch, rulebase):
    sc = get_scenario("S2")
    logs = []
    for fused in (False, True):
        team = BackendTeam(parse_backends([], 21), robot=ROBOT, seed=0)
        team.stop()
        if not fused:
            _without_compiled_step(monkeypatch)
        else:
            monkeypatch.undo()
        monkeypatch.setenv("SWARM_JIT", "1")
        logs.append(simulate(sc, robots=21, duration=1.0, dt=0.05, seed=0,
                             params=ControllerParams(), robot=ROBOT, rulebase=rulebase,
                             backends=team))
        q = logs[-1].q
        np.testing.assert_array_equal(q[-1, :, :2], q[0, :, :2])  # held (headings re-wrapped)
        np.testing.assert_allclose(np.cos(q[-1, :, 2] - q[0, :, 2]), 1.0)
        assert team.backends[0].rejected_commands == 0
    assert _differing(*logs) == []


def test_where_the_compiled_step_does_not_apply_the_engine_does_not_use_it(monkeypatch, rulebase):
    calls = _spy_on_maybe(monkeypatch)
    sc = get_scenario("S2")
    kw = dict(duration=0.2, dt=0.05, seed=0, robot=ROBOT, rulebase=rulebase)
    monkeypatch.setenv("SWARM_JIT", "0")
    simulate(sc, robots=21, params=ControllerParams(), **kw)
    monkeypatch.setenv("SWARM_JIT", "1")
    simulate(sc, robots=1, params=ControllerParams(), **kw)
    pioneer = BackendTeam(parse_backends(["0-2=pioneer"], 21), robot=ROBOT, seed=0)
    simulate(sc, robots=21, params=ControllerParams(), backends=pioneer, **kw)
    assert calls == [False, False, False]
    n_before = len(calls)
    simulate(sc, robots=21, params=ControllerParams(), outages=[(2, 0.05, 0.1)], **kw)
    assert len(calls) == n_before  # outages re-link the ring: the generic loop, not asked
    simulate(sc, robots=21, params=ControllerParams(), **kw)
    assert calls[-1] is True


def test_the_compiled_world_step_does_not_call_the_team_kernel(monkeypatch, rulebase):
    monkeypatch.setenv("SWARM_JIT", "1")

    def forbidden(*a, **k):
        raise AssertionError("team_step called")

    monkeypatch.setattr(jit, "team_step", forbidden)
    log = simulate(get_scenario("S2"), robots=21, duration=0.5, dt=0.05, seed=0,
                   params=ControllerParams(), robot=ROBOT, rulebase=rulebase)
    assert np.isfinite(log.q).all()
    assert engine.CompiledWorldStep is CompiledWorldStep


def _point_sets(rng):
    """Teams the grid must sense as the k-d tree does.

    Spread, on a lattice (many ties), two far clusters, sparse (most robots alone in
    range), and with non-finite rows.
    """
    for case in range(60):
        n = int(rng.integers(2, 500))
        kind = case % 5
        if kind == 0:
            pos = rng.uniform(-30, 30, (n, 2))
        elif kind == 1:
            pos = np.round(rng.uniform(-10, 10, (n, 2)) / 0.5) * 0.5
        elif kind == 2:
            pos = np.concatenate([rng.normal(0, 1, (n // 2, 2)),
                                  rng.normal(500, 1, (n - n // 2, 2))])
        elif kind == 3:
            pos = rng.uniform(-1e3, 1e3, (n, 2))
        else:
            pos = rng.uniform(-5, 5, (n, 2))
            pos[rng.integers(0, n, 3)] = np.nan
            pos[rng.integers(0, n)] = [np.inf, 0.0]
        yield pos, float(rng.choice([5.0, 0.7, 50.0, 0.0]))


def test_grid_sensing_is_the_k_d_tree_sensing(monkeypatch):
    """Closest robot (lowest index among ties) and smallest distance, as world_sim.step.sense."""
    from swarm_agent.core import shape_state
    from world_sim import step
    from world_sim.engine import ring_neighbours

    shape = shape_state(get_scenario("S2").schedule, 0.0)
    checked = 0
    rng_move = np.random.default_rng(1)
    for pos, rng_m in _point_sets(np.random.default_rng(0)):
        n = len(pos)
        q = np.concatenate([pos, np.zeros((n, 1))], axis=1)
        prev, nxt = ring_neighbours(n)
        wk = jit_world.WorldKernel(phi=np.zeros(n), prev=prev, nxt=nxt, valid=np.ones(n, bool),
                             params=ControllerParams(gains="fixed"), robot=ROBOT, rulebase=None,
                             sensor_range=rng_m, dt=0.05)
        # the reference: the k-d tree, or all n^2 distances where a position is not finite
        finite = bool(np.isfinite(pos).all())
        monkeypatch.setattr(step, "DENSE_MAX", 1 if finite else 10**6)
        with np.errstate(invalid="ignore"):
            ref = step.sense(pos, sensor_range=rng_m, contact=0.5)
        grid = wk.grid(q)
        assert grid is not None
        out = wk.step(q, np.zeros((n, 2)), shape, grid=grid)
        np.testing.assert_array_equal(out.obstacle, ref.obstacle)
        if out.far == 0 or out.separation <= rng_m:
            assert out.separation == ref.min_separation
        else:  # the search stopped at the range: only a bound, which the caller replaces
            assert ref.min_separation > rng_m
        # the next grid starts from this one's order (the hint): moved a little, then
        # shuffled far (past the insertion sort's budget), the same answers as the tree
        for moved in (pos + rng_move.normal(0, 0.05, pos.shape), rng_move.permutation(pos)):
            q2 = np.concatenate([moved, np.zeros((n, 1))], axis=1)
            with np.errstate(invalid="ignore"):
                ref2 = step.sense(moved, sensor_range=rng_m, contact=0.5)
            grid2 = wk.grid(q2)
            assert grid2 is not None
            np.testing.assert_array_equal(np.sort(grid2[5]), np.arange(n))  # a permutation
            assert (np.diff(grid2[6]) >= 0).all()
            out2 = wk.step(q2, np.zeros((n, 2)), shape, grid=grid2)
            np.testing.assert_array_equal(out2.obstacle, ref2.obstacle)
        checked += 1
    assert checked == 60


def test_a_team_the_grid_cannot_hold_is_sensed_by_the_k_d_tree(monkeypatch, rulebase):
    q0 = initial_poses(scaled_s2(300, ROBOT), 300, seed=0, robot=ROBOT)
    q0[5, :2] = [1e300, -1e300]  # 2^60 cells are not enough for this box
    kw = dict(robots=300, duration=0.5, dt=0.05, seed=0, params=ControllerParams(),
              robot=ROBOT, rulebase=rulebase, q0=q0)
    ref, fused = _both(monkeypatch, scaled_s2(300, ROBOT), **kw)
    assert _differing(ref, fused) == []
