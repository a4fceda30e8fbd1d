"""Scaling figures of the in-process engine: S2 grown with the team, 21 to 100,000 robots.

``python -m world_sim.bench_scale [--full] [--json FILE]`` runs S2 as ``swarm sim S2
--robots N`` does (the shape grown with the team, :mod:`swarm_agent.core.scaling`) for a
few steps at each size and prints flat figures under the keys of ``swarm bench``
(``sim_rtf_<n>``, ``sim_robot_steps_per_s_<n>``, ``sim_step_ms_<n>``,
``sim_scaling_10000_over_1000``, ``sim_peak_rss_mb_<n>``), each the median of the repeats.
Both wall time and CPU time (``time.process_time``) are measured: on a machine shared with
other work the CPU figures are the steadier ones. :func:`measure` is the function for
``swarm_agent.bench.suite``.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

from swarm_agent.core import ControllerParams, RobotParams, get_scenario
from swarm_agent.core.scaling import scale_scenario, team_scale
from swarm_agent.rulebase_io import load_rulebase

from .engine import simulate

__all__ = ["CASES", "measure"]

#: (robots, simulated seconds, repeats): quick and full.
CASES = {
    False: ((21, 30.0, 3), (1000, 2.0, 3), (10000, 1.0, 2)),
    True: ((21, 300.0, 3), (1000, 10.0, 3), (10000, 5.0, 3), (100000, 5.0, 1)),
}


def measure(cases: tuple[tuple[int, float, int], ...], *, dt: float = 0.05
            ) -> dict[str, list[float]]:
    """Run S2, grown for each team size, and time it.

    Parameters
    ----------
    cases : tuple of (robots, duration, repeats)
        Team sizes, simulated seconds and repeats.
    dt : float
        Control period, s.

    Returns
    -------
    dict of str to list of float
        Per case the figures of every repeat (``sim_rtf_<n>``, ``sim_rtf_cpu_<n>``,
        ``sim_step_ms_<n>``, ``sim_step_cpu_ms_<n>``, ``sim_robot_steps_per_s_<n>``,
        ``sim_peak_rss_mb_<n>``), and ``sim_scaling_10000_over_1000`` (and its CPU twin)
        when both sizes ran.
    """
    rb, p, r = load_rulebase(), ControllerParams(), RobotParams()
    base = get_scenario("S2")
    simulate(base, robots=300, duration=0.1, dt=dt, seed=0, params=p, robot=r, rulebase=rb)
    res: dict[str, list[float]] = {}
    for n, duration, reps in cases:
        sc = scale_scenario(base, team_scale(base, n, radius=r.radius))
        steps = round(duration / dt) + 1
        for _ in range(reps):
            w0, c0 = time.perf_counter(), time.process_time()
            simulate(sc, robots=n, duration=duration, dt=dt, seed=0, params=p, robot=r,
                     rulebase=rb)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            for key, v in ((f"sim_rtf_{n}", duration / wall), (f"sim_rtf_cpu_{n}", duration / cpu),
                           (f"sim_step_ms_{n}", wall / steps * 1e3),
                           (f"sim_step_cpu_ms_{n}", cpu / steps * 1e3),
                           (f"sim_robot_steps_per_s_{n}", n * steps / wall)):
                res.setdefault(key, []).append(v)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 * 1.048576
        res[f"sim_peak_rss_mb_{n}"] = [peak]  # of the process so far: a bound for this size
    for kind in ("", "cpu_"):
        a, b = res.get(f"sim_step_{kind}ms_1000"), res.get(f"sim_step_{kind}ms_10000")
        if a and b:
            res[f"sim_scaling_{kind}10000_over_1000"] = [statistics.median(b) /
                                                        statistics.median(a)]
    return res


def main(argv: list[str] | None = None) -> None:
    """``python -m world_sim.bench_scale [--full] [--json FILE]``."""
    args = sys.argv[1:] if argv is None else argv
    raw = measure(CASES["--full" in args])
    out: dict[str, object] = {k: statistics.median(v) for k, v in raw.items()}
    out["loadavg"] = list(os.getloadavg())
    for k, v in out.items():
        print(f"{k:36s} {v:.4g}" if isinstance(v, float) else f"{k:36s} {v}")
    if "--json" in args:
        Path(args[args.index("--json") + 1]).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
