"""Benchmarks of the core: one controller step and a whole in-process S2 run.

Run with ``python -m world_sim.bench [--quick]``; prints a table and a JSON line. Figures are
medians over repeats with the spread (min-max); compare them as ratios within one run.
"""

from __future__ import annotations

import json
import platform
import sys
import time

import numpy as np

from swarm_agent.core import (
    ControlInput,
    ControllerParams,
    RobotParams,
    control_step,
    get_scenario,
    shape_state,
)
from swarm_agent.rulebase_io import load_rulebase

from .engine import simulate


def _controller_step_us(repeats: int) -> list[float]:
    rb, p, r = load_rulebase(), ControllerParams(), RobotParams()
    shape = shape_state(get_scenario("S2").schedule, 30.0)
    inp = ControlInput(q=np.array([[9.0, 0.1, 1.5]]), wheels=np.zeros((1, 2)), phi=np.zeros(1),
                       q_prev=np.array([[8.0, -2.0, 1.2]]), phi_prev=np.array([-0.3]),
                       prev_valid=np.ones(1, bool), q_next=np.array([[8.0, 2.0, 1.8]]),
                       phi_next=np.array([0.3]), next_valid=np.ones(1, bool),
                       obstacle=np.array([[9.5, 0.5]]))
    out = []
    for _ in range(repeats):
        n = 300
        t0 = time.perf_counter()
        for _ in range(n):
            control_step(inp, shape, params=p, robot=r, rulebase=rb)
        out.append((time.perf_counter() - t0) / n * 1e6)
    return out


def _sim_s2_s(repeats: int, duration: float) -> list[float]:
    rb, p, r = load_rulebase(), ControllerParams(), RobotParams()
    sc = get_scenario("S2")
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(sc, robots=21, duration=duration, dt=0.05, seed=0, params=p, robot=r, rulebase=rb)
        out.append(time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> None:
    """Run the benchmarks and print the figures."""
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    steps = _controller_step_us(3 if quick else 5)
    duration = 30.0 if quick else 300.0
    sims = _sim_s2_s(1 if quick else 3, duration)
    rtf = [duration / s for s in sims]
    res = {
        "controller_step_us": float(np.median(steps)),
        "controller_step_us_spread": [float(min(steps)), float(max(steps))],
        "sim_s2_21_wall_s": float(np.median(sims)),
        "sim_s2_21_duration_s": duration,
        "sim_rtf_21": float(np.median(rtf)),
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpu": platform.processor() or platform.machine()},
    }
    print(f"controller step (1 robot): {res['controller_step_us']:.0f} us "
          f"(spread {min(steps):.0f}-{max(steps):.0f})")
    print(f"in-process S2, 21 robots, {duration:.0f} s at dt=0.05: {res['sim_s2_21_wall_s']:.2f} s wall, "
          f"real-time factor {res['sim_rtf_21']:.0f}")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
