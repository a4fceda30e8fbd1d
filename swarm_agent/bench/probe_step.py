"""The compiled world step's parts on CPU time: ``python -m swarm_agent.bench.probe_step N [THREADS] [REPS]``.

Runs S2 scaled to ``N`` robots (``swarm sim S2-10k``'s preset, :func:`.scaling.team_scale`)
with the compiled back-end for 6 steps, keeps the last step's state, then calls
:meth:`world_sim.jit_world.WorldKernel.step` on it ``REPS`` times each way and prints one
line of JSON: the CPU time (user + system, all threads) a robot of the grid's build
(``grid_us``), of the step sensing from the grid (``step_grid_us``) and of the step with the
obstacles given (``step_given_us``, no sensing), the least and the median over the reps.
``THREADS`` (default 1) is how many slices each pass is cut into (the compiled team's
:func:`swarm_agent.core.jit.threads`). docs/benchmarks.md quotes it.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

__all__ = ["main"]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Time the parts; print and return them."""
    os.environ["SWARM_JIT"] = "1"
    import world_sim.jit_world as jw
    from swarm_agent.core import ControllerParams, RobotParams, get_scenario
    from swarm_agent.core.scaling import scale_scenario, team_scale
    from swarm_agent.rulebase_io import load_rulebase
    from world_sim.engine import simulate

    args = sys.argv[1:] if argv is None else argv
    n = int(args[0])
    threads = int(args[1]) if len(args) > 1 else 1
    reps = int(args[2]) if len(args) > 2 else 5
    if n < 2 or threads < 1 or reps < 1:
        raise SystemExit("usage: probe_step N>=2 [THREADS>=1] [REPS>=1]")
    p, r = ControllerParams(), RobotParams()
    sc = get_scenario("S2")
    sc = scale_scenario(sc, team_scale(sc, n, radius=r.radius))
    saved: dict[str, Any] = {}
    step = jw.WorldKernel.step

    def keep(self: Any, q: Any, wheels: Any, shape: Any, **kw: Any) -> Any:
        saved.update(kernel=self, q=q.copy(), wheels=wheels.copy(), shape=shape)
        return step(self, q, wheels, shape, **kw)

    jw.WorldKernel.step = keep  # type: ignore[method-assign]
    try:
        simulate(sc, robots=n, duration=0.3, dt=0.05, seed=0, params=p, robot=r,
                 rulebase=load_rulebase())
    finally:
        jw.WorldKernel.step = step  # type: ignore[method-assign]
    jw.threads = lambda: threads  # the passes' slices (jw imported the name from jit)
    k, q, w, sh = saved["kernel"], saved["q"], saved["wheels"], saved["shape"]

    def cpu(f: Callable[[], Any]) -> list[float]:
        got = []
        for _ in range(reps):
            c0 = time.process_time()
            f()
            got.append((time.process_time() - c0) / n * 1e6)
        return [min(got), statistics.median(got)]

    grid = k.grid(q)
    ob = k.step(q, w, sh, grid=grid).obstacle
    out = {"n": n, "threads": threads, "reps": reps,
           "grid_us": cpu(lambda: k.grid(q)),
           "step_grid_us": cpu(lambda: k.step(q, w, sh, grid=grid)),
           "step_given_us": cpu(lambda: k.step(q, w, sh, obstacle=ob))}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
