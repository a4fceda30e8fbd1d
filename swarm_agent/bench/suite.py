"""Benchmark suite: the controller step, the in-process simulator and the distributed runtime.

``swarm bench [--quick] [--json FILE]`` (or ``python -m swarm_agent.bench.suite``) runs it, prints a
table and writes flat JSON: each figure's median under its key and ``[min, max]`` of the
repeats under ``<key>_spread``.

The regression guard (:func:`check`) compares a run with the figures recorded in
``docs/data/bench-baseline.json`` (``quick`` and ``full``) and fails only on a gross
regression: more than ``factor`` (3) times slower. The probes that need a fresh process
(:mod:`.probe_jit`, :mod:`.probe_large`) run as modules, ``python -m``.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    Scenario,
    control_step,
    control_step_one,
    get_scenario,
    jit,
    shape_state,
)
from swarm_agent.core.scaling import scale_scenario, team_scale
from swarm_agent.rulebase_io import load_rulebase
from world_sim.engine import simulate

from .child import run_child, sim_e2e_run, sim_e2e_wall
from .distributed import measure, wire_bytes

__all__ = ["BASELINE", "check", "machine", "main", "recorded", "run"]

#: Where the recorded figures live: ``{"quick": {...}, "full": {...}}``.
BASELINE = Path(__file__).resolve().parents[2] / "docs" / "data" / "bench-baseline.json"

#: Figures where larger is better; every other figure is a time or a size.
HIGHER_IS_BETTER = ("sim_rtf_", "sim_robot_steps_per_s_", "lockstep_rtf_", "peer_ratio_")


def _one_robot_input(obstacle: bool) -> ControlInput:
    """The agent's input: robot 0 of S2 near its slot, two neighbours, optionally a robot 0.64 m away."""
    return ControlInput(q=np.array([[9.0, 0.1, 1.5]]), wheels=np.array([[0.1, 0.12]]),
                        phi=np.zeros(1), q_prev=np.array([[8.0, -2.0, 1.2]]),
                        phi_prev=np.array([-0.3]), prev_valid=np.ones(1, bool),
                        q_next=np.array([[8.0, 2.0, 1.8]]), phi_next=np.array([0.3]),
                        next_valid=np.ones(1, bool),
                        obstacle=np.array([[9.5, 0.5]]) if obstacle else np.full((1, 2), np.nan))


def _per_call_us(fn: Callable[[], Any], calls: int, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / calls * 1e6)
    return out


def _controller(quick: bool) -> dict[str, list[float]]:
    rb, r = load_rulebase(), RobotParams()
    shape = shape_state(get_scenario("S2").schedule, 30.0)
    res: dict[str, list[float]] = {}
    reps = 5 if quick else 9
    for name, gains, obstacle in (("controller_step_us", "fuzzy", True),
                                  ("controller_step_us_free", "fuzzy", False),
                                  ("controller_step_us_fixed", "fixed", True)):
        def step(p: ControllerParams = ControllerParams(gains=gains),
                 ob: tuple[float, float] | None = (9.5, 0.5) if obstacle else None) -> None:
            # the agent's call: its own state, two neighbours and the sensed robot as floats
            control_step_one((9.0, 0.1, 1.5), (0.1, 0.12), 0.0, ((8.0, -2.0, 1.2), -0.3),
                             ((8.0, 2.0, 1.8), 0.3), ob, shape, params=p, robot=r, rulebase=rb)

        res[name] = _per_call_us(step, 400, reps)
    arr = _one_robot_input(True)
    res["controller_step_us_arrays"] = _per_call_us(
        lambda: control_step(arr, shape, params=ControllerParams(), robot=r, rulebase=rb), 400, reps)
    return res


def _sim(quick: bool, large_duration: float = 300.0) -> dict[str, list[float]]:
    with _jit_env("0"):
        res = _sim_numpy(quick)
        res.update(_sim_mujoco(quick))
    with tempfile.TemporaryDirectory() as cache:  # one numba cache: compiled once, then loaded
        res.update(_sim_jit(_SIM_CASES[quick], cache))
        res.update(_sim_e2e(quick, cache))
    if not quick:
        res.update(_sim_huge())
        res.update(_sim_large(large_duration, res))
    return res


#: ``swarm sim S2-100k --jit``'s simulated seconds in :func:`_sim_huge` (200 steps), and the
#: million robots' (10 steps).
HUGE_E2E_S = 10.0
MILLION_S = 0.5


def _sim_huge(big: tuple[int, tuple[str, ...], float] = (1_000_000, ("S2-1M",), MILLION_S),
              e2e: tuple[int, tuple[str, ...], float] = (100_000, ("S2-100k",), HUGE_E2E_S)
              ) -> dict[str, list[float]]:
    """The compiled team at 1,000,000 and 100,000 robots, end to end and in the loop.

    * ``sim_wall_s_1000000_jit``, ``sim_robot_steps_per_s_1000000_jit``,
      ``sim_peak_rss_mb_1000000_jit``, ``sim_cpu_s_1000000_jit``: :mod:`.probe_large`'s loop
      of 10 steps (11 samples), S2 scaled to a million robots, into the columnar log; the
      child's peak RSS and CPU time;
    * ``sim_wall_s_1000000_jit_e2e``, ``sim_peak_rss_mb_1000000_jit_e2e``,
      ``sim_cpu_s_1000000_jit_e2e``: ``swarm sim S2-1M --jit --duration 0.5 --no-figures``
      end to end;
    * ``sim_wall_s_100000_jit_e2e``, ``sim_rtf_100000_jit_e2e``,
      ``sim_peak_rss_mb_100000_jit_e2e``, ``sim_cpu_s_100000_jit_e2e``: ``swarm sim S2-100k
      --jit --duration 10 --no-figures`` end to end (issue 31's figure), after one untimed
      short run that completes the numba cache for that size.

    ``big`` and ``e2e`` are (robots, ``swarm sim`` preset arguments, simulated seconds).
    Absent without numba. Each peak RSS and CPU time is that child's own (``wait4``).
    """
    if not jit.available():
        return {}
    res: dict[str, list[float]] = {}
    env = {**os.environ, "SWARM_JIT": "1"}
    n, preset, duration = big
    got = run_child([sys.executable, "-m", "swarm_agent.bench.probe_large", str(n),
                     str(duration)], env=env)
    if got.code != 0 or not got.out.split():
        raise RuntimeError(f"the {n}-robot bench run failed (exit {got.code})")
    loop = float(got.out.split()[0])
    res[f"sim_wall_s_{n}_jit"] = [loop]
    res[f"sim_robot_steps_per_s_{n}_jit"] = [n * (round(duration / 0.05) + 1) / loop]
    res[f"sim_peak_rss_mb_{n}_jit"], res[f"sim_cpu_s_{n}_jit"] = [got.rss_mb], [got.cpu_s]
    got = sim_e2e_run([*preset, "--duration", f"{duration:g}"], compiled=True)
    res[f"sim_wall_s_{n}_jit_e2e"], res[f"sim_peak_rss_mb_{n}_jit_e2e"] = [got.wall], [got.rss_mb]
    res[f"sim_cpu_s_{n}_jit_e2e"] = [got.cpu_s]
    n, preset, duration = e2e
    sim_e2e_run([*preset, "--duration", "0.2"], compiled=True)  # completes the cache
    got = sim_e2e_run([*preset, "--duration", f"{duration:g}"], compiled=True)
    res[f"sim_wall_s_{n}_jit_e2e"] = [got.wall]
    res[f"sim_rtf_{n}_jit_e2e"] = [duration / got.wall]
    res[f"sim_peak_rss_mb_{n}_jit_e2e"], res[f"sim_cpu_s_{n}_jit_e2e"] = [got.rss_mb], [got.cpu_s]
    res[f"sim_duration_s_{n}_jit_e2e"] = [duration]
    return res


#: Team sizes of the full bench's large runs, with their simulated seconds (None: the
#: ``large_duration`` argument, 300 s by default). 100,000 robots run 100 steps.
_LARGE_CASES: tuple[tuple[int, float | None, tuple[str, ...]], ...] = (
    (10000, None, ("0", "1")), (100000, 5.0, ("0", "1")))


def _sim_large(large_duration: float, done: dict[str, list[float]]) -> dict[str, list[float]]:
    """S2 at 10,000 and 100,000 robots in a child process each: RTF and peak RSS (VmHWM).

    The engine's own time is the loop (``simulate``); the peak resident memory is the whole
    child's (``wait4``), import, log and summary included.
    """
    from swarm_agent.core import jit

    res: dict[str, list[float]] = {}
    for n, fixed, modes in _LARGE_CASES:
        duration = large_duration if fixed is None else fixed
        for mode in modes:
            if mode == "1" and not jit.available():
                continue
            suffix = "_jit" if mode == "1" else ""
            env = {**os.environ, "SWARM_JIT": mode}
            got = run_child([sys.executable, "-m", "swarm_agent.bench.probe_large", str(n),
                             str(duration)], env=env)
            if got.code != 0 or not got.out.split():
                raise RuntimeError(f"the {n}-robot bench run failed (exit {got.code})")
            out = got.out
            loop = float(out.split()[0])
            res[f"sim_wall_s_{n}{suffix}"] = [loop]
            res[f"sim_rtf_{n}{suffix}"] = [duration / loop]
            res[f"sim_robot_steps_per_s_{n}{suffix}"] = [n * (round(duration / 0.05) + 1) / loop]
            res[f"sim_duration_s_{n}{suffix}"] = [duration]
            res[f"sim_peak_rss_mb_{n}{suffix}"] = [got.rss_mb]
    if "sim_wall_s_1000" in done and "sim_wall_s_10000" in res:
        per_1000 = statistics.median(done["sim_wall_s_1000"]) / (_SIM_CASES[False][2][1] / 0.05 + 1)
        per_10000 = res["sim_wall_s_10000"][0] / (round(large_duration / 0.05) + 1)
        res["sim_scaling_10000_over_1000"] = [per_10000 / per_1000]
    return res


#: (robots, simulated seconds, repeats) of the in-process runs; the 21-robot full case is S2 whole.
_SIM_CASES = {True: ((21, 30.0, 3), (100, 10.0, 3), (1000, 1.0, 3)),
              False: ((21, 300.0, 3), (100, 60.0, 3), (1000, 10.0, 3))}


def _sim_numpy(quick: bool) -> dict[str, list[float]]:
    res = _sim_runs(_SIM_CASES[quick], "")
    res.update({f"sim_duration_s_{n}": [d] for n, d, _ in _SIM_CASES[quick]})
    return res


#: (robots, simulated seconds, repeats) of the mujoco backend's runs (S2, every robot on it).
_MUJOCO_CASES = {True: ((21, 30.0, 2), (100, 10.0, 2)), False: ((21, 300.0, 3), (100, 60.0, 3))}


def _sim_mujoco(quick: bool) -> dict[str, list[float]]:
    """S2 with every robot on the ``mujoco`` backend, against ``ideal`` in the same run.

    Each repeat runs the ideal team, then the mujoco team, on the same settings (numpy
    kernel), so that both see the same load: ``sim_rtf_N_mujoco``, ``sim_rtf_N_ideal_paired``
    and their ratio of wall times ``mujoco_cost_N``. Building the world (the MJCF compiled
    into an MjModel) is timed apart, ``mujoco_build_s_N``. Nothing without the ``[physics]``
    extra.
    """
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return {}
    from world_sim.backends import BackendTeam, parse_backends

    rb, p, r = load_rulebase(), ControllerParams(), RobotParams()
    res: dict[str, list[float]] = {}
    for n, duration, reps in _MUJOCO_CASES[quick]:
        sc = scaled_s2(n, r)
        walls: dict[str, list[float]] = {"ideal": [], "mujoco": []}
        build: list[float] = []
        for _ in range(reps):
            for kind in ("ideal", "mujoco"):
                t0 = time.perf_counter()
                team = BackendTeam(parse_backends([kind], n), robot=r, seed=0)
                t1 = time.perf_counter()
                simulate(sc, robots=n, duration=duration, dt=0.05, seed=0, params=p, robot=r,
                         rulebase=rb, backends=team)
                walls[kind].append(time.perf_counter() - t1)
                if kind == "mujoco":
                    build.append(t1 - t0)
        res[f"sim_rtf_{n}_mujoco"] = [duration / w for w in walls["mujoco"]]
        res[f"sim_rtf_{n}_ideal_paired"] = [duration / w for w in walls["ideal"]]
        res[f"mujoco_cost_{n}"] = [a / b for a, b in zip(walls["mujoco"], walls["ideal"], strict=True)]
        res[f"mujoco_build_s_{n}"] = build
        res[f"sim_duration_s_{n}_mujoco"] = [duration]
    return res


@contextlib.contextmanager
def _numba_cache(cache: str | None) -> Iterator[str]:
    """``cache``, or a fresh temporary directory for the block."""
    if cache is not None:
        yield cache
        return
    with tempfile.TemporaryDirectory() as fresh:
        yield fresh


def _sim_jit(cases: tuple[tuple[int, float, int], ...],
             cache: str | None = None) -> dict[str, list[float]]:
    """The compiled back-end (numba, optional): start-up, then the same runs as above.

    ``cache`` is an empty ``NUMBA_CACHE_DIR`` (a fresh one if None): the first probe compiles
    into it, the second loads it.
    """
    if not jit.available():
        return {}
    res: dict[str, list[float]] = {}
    with _numba_cache(cache) as cache_dir:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
        for key in ("jit_compile_s", "jit_load_s"):  # an empty cache, then the one just written
            out = subprocess.run([sys.executable, "-m", "swarm_agent.bench.probe_jit"], env=env,
                                 capture_output=True, text=True, timeout=600, check=True)
            res[key] = [float(out.stdout.split()[-1])]
    with _jit_env("1"):
        res.update(_sim_runs(cases, "_jit"))
    return res


#: The end-to-end runs: (robots, simulated seconds, timed repeats); the stepping loop's
#: 21-robot case (quick: 30 s, full: S2's 300 s).
_E2E_CASES = {True: (21, 30.0, 1), False: (21, 300.0, 3)}

def _sim_e2e(quick: bool, cache: str | None = None) -> dict[str, list[float]]:
    """``swarm sim S2 --no-figures`` end to end, numpy and ``--jit``: ``sim_rtf_21(_jit)_e2e``.

    The figure a user sees, beside the stepping loop's ``sim_rtf_21(_jit)``. The ``--jit``
    runs use ``NUMBA_CACHE_DIR`` = ``cache`` (:func:`_sim_jit`'s, or a fresh one) that one
    short untimed run completes first, so they time a later run's loading of the cache, not
    compilation (``jit_compile_s`` is that).
    """
    n, duration, reps = _E2E_CASES[quick]
    res: dict[str, list[float]] = {}
    modes = [False] + ([True] if jit.available() else [])
    with _numba_cache(cache) as cache_dir:
        env = {"NUMBA_CACHE_DIR": cache_dir, "SWARM_JIT": "0"}
        if jit.available():
            sim_e2e_wall(n, min(duration, 1.0), compiled=True, env=env)  # completes the cache
        walls: dict[bool, list[float]] = {m: [] for m in modes}
        for _ in range(reps):  # interleaved, so that both see the same load
            for mode in modes:
                walls[mode].append(sim_e2e_wall(n, duration, compiled=mode, env=env))
    for mode, ws in walls.items():
        suffix = "_jit_e2e" if mode else "_e2e"
        res[f"sim_wall_s_{n}{suffix}"] = ws
        res[f"sim_rtf_{n}{suffix}"] = [duration / w for w in ws]
    res[f"sim_duration_s_{n}_e2e"] = [duration]
    return res


def scaled_s2(n: int, robot: RobotParams) -> Scenario:
    """S2 for ``n`` robots as ``swarm sim S2 --robots n`` runs it (``--spacing auto``).

    The paper's preset itself at its 21 robots (factor exactly 1); grown with the team above
    it, so that slots keep two footprints plus a margin apart (core/scaling.py). Unscaled,
    10,000 slots lie 5 mm apart and the bench would time the overlap bookkeeping.
    """
    sc = get_scenario("S2")
    return scale_scenario(sc, team_scale(sc, n, radius=robot.radius))


def _sim_runs(cases: tuple[tuple[int, float, int], ...], suffix: str) -> dict[str, list[float]]:
    """Wall time, real-time factor and robot-steps per second of S2 for each case."""
    rb, p, r = load_rulebase(), ControllerParams(), RobotParams()
    # Warm-up, untimed: first calls (or compilation), and the k-d tree's import (scipy) used
    # above 256 robots.
    simulate(get_scenario("S2"), robots=300, duration=0.1, dt=0.05, seed=0, params=p, robot=r,
             rulebase=rb)
    res: dict[str, list[float]] = {}
    for n, duration, reps in cases:
        sc = scaled_s2(n, r)
        walls = []
        for _ in range(reps):
            t0 = time.perf_counter()
            simulate(sc, robots=n, duration=duration, dt=0.05, seed=0, params=p, robot=r,
                     rulebase=rb)
            walls.append(time.perf_counter() - t0)
        steps = round(duration / 0.05) + 1
        res[f"sim_wall_s_{n}{suffix}"] = walls
        res[f"sim_rtf_{n}{suffix}"] = [duration / w for w in walls]
        res[f"sim_robot_steps_per_s_{n}{suffix}"] = [n * steps / w for w in walls]
    return res


@contextlib.contextmanager
def _jit_env(value: str) -> Iterator[None]:
    """``SWARM_JIT=value`` for the block (the numpy figures are numpy whatever the caller set)."""
    old = os.environ.get("SWARM_JIT")
    os.environ["SWARM_JIT"] = value
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("SWARM_JIT", None)
        else:
            os.environ["SWARM_JIT"] = old


def _distributed(agents: list[int], duration: float, repeats: int = 1) -> dict[str, list[float]]:
    """Lockstep and real-time runs of S2 with each team size, ``repeats`` times (interleaved)."""
    res: dict[str, list[float]] = {}

    def add(key: str, value: float) -> None:
        res.setdefault(key, []).append(float(value))

    for _ in range(repeats):
        for n in agents:
            lock = measure(scenario="S2", robots=n, duration=duration, mode="lockstep",
                           gains="fuzzy")
            add(f"lockstep_tick_ms_p50_{n}", lock["tick_ms"]["p50"])
            add(f"lockstep_tick_ms_p99_{n}", lock["tick_ms"]["p99"])
            add(f"lockstep_rtf_{n}", lock["real_time_factor"])
            for role, ms in lock.get("cpu_ms_per_tick", {}).items():  # CPU per tick, per process
                add(f"lockstep_cpu_ms_per_tick_{role}_{n}", ms)
            if lock["agent_peak_rss_mib"]:
                add(f"agent_rss_mb_{n}", lock["agent_peak_rss_mib"]["max"] * 1.048576)
            rt = measure(scenario="S2", robots=n, duration=duration, mode="realtime",
                         gains="fuzzy")
            if rt["agent_loop_jitter_p99_ms_max"] is not None:
                add(f"realtime_jitter_ms_p99_{n}", rt["agent_loop_jitter_p99_ms_max"])
            if rt.get("world_jitter_ms"):
                add(f"realtime_world_jitter_ms_p99_{n}", rt["world_jitter_ms"]["p99"])
            for key in ("agent_miss_pct_max", "agent_cpu_pct_mean"):
                if rt.get(key) is not None:
                    add(f"realtime_{key}_{n}", rt[key])
            for role, pct in rt.get("cpu_pct", {}).items():
                if role != "agent":
                    add(f"realtime_cpu_pct_{role}_{n}", pct)
            if rt["agent_peak_rss_mib"]:
                add(f"agent_rss_mb_realtime_{n}", rt["agent_peak_rss_mib"]["max"] * 1.048576)
            if rt.get("agent_pss_mib_mean"):
                add(f"agent_pss_mb_realtime_{n}", rt["agent_pss_mib_mean"] * 1.048576)
    rss = [max(v) for k, v in res.items() if k.startswith("agent_rss_mb_")]
    if rss:
        res["agent_rss_mb"] = [max(rss)]
    return res


#: The worlds of the peer probe (world_sim/bench_peers.py) and their keys' infix.
_PEER_WORLDS = (("dash", ""), ("moving", "moving_"))
#: Rounds of the end-to-end comparison with the moving world per team size (quick, full):
#: each round runs IR-SIM's child, ours with numpy, IR-SIM's again, ours with ``--jit``.
PEER_ROUNDS = {True: 2, False: 3}


def _irsim_child(n: int, steps: int, world: str) -> dict[str, Any]:
    """One IR-SIM child (:mod:`world_sim.bench_peers`): its JSON, wall (``e2e_s``) and CPU (``cpu_s``)."""
    from world_sim import bench_peers

    got = run_child(bench_peers.child_command(n, steps, world), env=bench_peers.child_env())
    out = bench_peers.child_result(n, world, got.code, got.out, got.err)
    out["e2e_s"], out["cpu_s"] = got.wall, got.cpu_s
    return out


def _peers(quick: bool, done: dict[str, list[float]]) -> dict[str, list[float]]:
    """IR-SIM on the bench's team sizes in both worlds, and ours over it (same run).

    For each size: IR-SIM's stepping figure in each world and our stepping loop's over it
    (``peer_ratio_N``, ``peer_ratio_moving_N``, and ``_jit``). Then end to end on the same
    number of steps, each child from spawn to exit: IR-SIM's ``dash`` child against
    ``swarm sim S2 --robots N --no-figures`` once (``peer_ratio_e2e_N``), and the moving
    world in :data:`PEER_ROUNDS` interleaved rounds, IR-SIM's child before each of ours
    (numpy, then ``--jit``: A B A B, so that a change of the machine's load falls on both):
    ``peer_ratio_moving_e2e_N[_jit]`` is each pair's IR-SIM wall over ours,
    ``peer_ratio_moving_e2e_cpu_N[_jit]`` the same on the children's CPU time (user +
    system, ``wait4``), the figure a shared machine changes least.
    """
    res: dict[str, list[float]] = {}
    env = {"SWARM_JIT": "0"}
    modes = [False] + ([True] if jit.available() else [])
    with tempfile.TemporaryDirectory() as cache:
        env["NUMBA_CACHE_DIR"] = cache
        for n, _, _ in _SIM_CASES[quick]:
            steps = max(20, min(600, 20000 // n))
            if jit.available():
                # untimed: a team size's first --jit run compiles what the size needs (at
                # 1000 robots 11 s against 5-6 s for the next ones, 25 Dec 2026)
                sim_e2e_wall(n, 0.1, compiled=True, env=env)
            order = [("dash", False)] + [("moving", m) for _ in range(PEER_ROUNDS[quick])
                                         for m in modes]
            runs = []  # (world, key, IR-SIM's child, ours just after it)
            for world, mode in order:
                g = _irsim_child(n, steps, world)
                c = sim_e2e_run(["S2", "--robots", str(n), "--duration", f"{steps * 0.05:g}"],
                                compiled=mode, env=env)
                runs.append((world, "_jit" if mode else "", g, c))
            for world, key, g, c in runs:
                infix = dict(_PEER_WORLDS)[world]
                res.setdefault(f"peer_ours_{infix}e2e_s_{n}{key}", []).append(c.wall)
                res.setdefault(f"peer_ours_{infix}e2e_cpu_s_{n}{key}", []).append(c.cpu_s)
                res.setdefault(f"peer_ratio_{infix}e2e_{n}{key}", []).append(g["e2e_s"] / c.wall)
                res.setdefault(f"peer_ratio_{infix}e2e_cpu_{n}{key}", []).append(
                    g["cpu_s"] / c.cpu_s)
            for world, infix in _PEER_WORLDS:
                got = [g for w, _, g, _ in runs if w == world]
                rate = statistics.median(float(g["robot_steps_per_s"]) for g in got)
                res[f"peer_irsim_{infix}robot_steps_per_s_{n}"] = [rate]
                res[f"peer_irsim_{infix}in_motion_{n}"] = [min(g["moving_fraction"] for g in got)]
                res[f"peer_irsim_{infix}colliding_{n}"] = [max(g["colliding_fraction"] for g in got)]
                res[f"peer_irsim_{infix}e2e_s_{n}"] = [g["e2e_s"] for g in got]
                res[f"peer_irsim_{infix}e2e_cpu_s_{n}"] = [g["cpu_s"] for g in got]
                for key in ("", "_jit"):
                    mine = done.get(f"sim_robot_steps_per_s_{n}{key}")
                    if mine:
                        res[f"peer_ratio_{infix}{n}{key}"] = [statistics.median(mine) / rate]
    return res


def machine() -> dict[str, Any]:
    """Cores, CPU model, Python and numpy versions, and the load average at the start."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cores": os.cpu_count(), "cpu": cpu, "python": platform.python_version(),
            "numpy": np.__version__, "platform": platform.platform(),
            "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run(*, quick: bool, distributed: list[int] | None = None, duration: float = 30.0,
        repeats: int = 1, log: Callable[[str], None] | None = None,
        large_duration: float = 300.0, peers: bool = False) -> dict[str, Any]:
    """Run the suite; return flat figures (median, ``_spread``) and ``machine``.

    ``large_duration`` is the simulated length of the full bench's 10,000-robot runs (the
    target of ``sim_peak_rss_mb_10000`` is a 300 s run).
    """
    raw: dict[str, list[float]] = {}
    started = time.time()
    for name, part in (("controller", lambda: _controller(quick)), ("simulator", lambda: _sim(quick, large_duration))):
        if log:
            log(f"benchmark: {name}")
        raw.update(part())
    for n in (21, 100):
        raw.update({k: [float(v)] for k, v in wire_bytes(n).items()})
    if peers:
        if log:
            log("benchmark: IR-SIM on the same team sizes")
        raw.update(_peers(quick, raw))
    if distributed:
        if log:
            log(f"benchmark: distributed ({', '.join(map(str, distributed))} agents)")
        raw.update(_distributed(distributed, duration, repeats))
    out: dict[str, Any] = {"quick": quick, "machine": machine()}
    for k, v in raw.items():
        out[k] = float(statistics.median(v))
        if len(v) > 1:
            out[f"{k}_spread"] = [float(min(v)), float(max(v))]
    out["bench_wall_s"] = time.time() - started
    return out


def recorded(path: Path = BASELINE, *, quick: bool = True) -> dict[str, float]:
    """Figures recorded in the baseline file: its ``quick`` or ``full`` object."""
    label = "quick" if quick else "full"
    data = json.loads(path.read_text())
    if not isinstance(data, dict) or not isinstance(data.get(label), dict):
        raise ValueError(f"{path}: no {label!r} object of figures")
    return {k: float(v) for k, v in data[label].items() if isinstance(v, (int, float))}


def check(result: dict[str, Any], baseline: dict[str, float], *, factor: float = 3.0) -> list[str]:
    """Gross regressions of ``result`` against ``baseline``: a figure ``factor`` times worse."""
    bad = []
    for key, ref in baseline.items():
        if key.endswith("_spread") or key not in result or ref <= 0.0:
            continue
        new = float(result[key])
        higher = key.startswith(HIGHER_IS_BETTER)
        worse = new * factor < ref if higher else new > factor * ref
        if worse:
            bad.append(f"{key}: {new:.4g} against {ref:.4g} recorded ({'higher' if higher else 'lower'}"
                       f" is better, limit {factor:g}x)")
    return bad


def table(res: dict[str, Any]) -> list[str]:
    """Lines of the printed table: figure, median, spread."""
    lines = []
    for k, v in res.items():
        if k.endswith("_spread") or not isinstance(v, float):
            continue
        sp = res.get(f"{k}_spread")
        lines.append(f"{k:40s} {v:14.4g}" + (f"   [{sp[0]:.4g} .. {sp[1]:.4g}]" if sp else ""))
    return lines


def main(argv: list[str] | None = None) -> None:
    """``python -m swarm_agent.bench.suite [--quick] [--json FILE]``: see ``swarm bench --help``."""
    args = sys.argv[1:] if argv is None else argv
    res = run(quick="--quick" in args, log=lambda s: print(s, file=sys.stderr))
    print("\n".join(table(res)))
    if "--json" in args:
        Path(args[args.index("--json") + 1]).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
