"""The agent's step and the compiled world step of an older tree against this one's, in one process.

As :mod:`.ab_core` (whose :func:`~.ab_core.old_core` it uses), for the hosts that module does
not time: ``control_step_one`` (the agent's call, as ``bench.suite`` times it, in its three
variants) and the compiled world step ``WorldKernel.step`` at 21 and 10,000 robots (what
``sim_rtf_21_jit`` and ``sim_rtf_10000_jit`` run each step; the old tree's from its
``core/jit_world.py``). Blocks of calls interleaved, CPU time (``process_time``: the world
step runs on threads from 1000 robots); the ratio is new over old, the median of the
blocks' ratios and the best over the best. The first call of each checks that both give the
same wheels to 1e-9::

    python -m swarm_agent.bench.ab_hosts aea3b5d          # --controller paper, the shared law
    python -m swarm_agent.bench.ab_hosts --tree /path/to/old/checkout --blocks 21
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .ab_core import OLD_PACKAGE, old_core

__all__ = ["main"]


def _params(c: Any, controller: str, **changes: Any) -> Any:
    """The tree ``c``'s preset ``controller``.

    ``paper`` is the same law on every tree since aea3b5d; the default controller changed
    with issue 28.
    """
    return importlib.import_module(f"{c.__name__}.params").controller_preset(controller, **changes)


def _agent(c: Any, gains: str, obstacle: bool, rb: Any, controller: str) -> Callable[[], Any]:
    shape = c.shape_state(c.get_scenario("S2").schedule, 30.0)
    p, r = _params(c, controller, gains=gains), c.RobotParams()
    ob = (9.5, 0.5) if obstacle else None
    return lambda: c.control_step_one((9.0, 0.1, 1.5), (0.1, 0.12), 0.0, ((8.0, -2.0, 1.2), -0.3),
                                      ((8.0, 2.0, 1.8), 0.3), ob, shape, params=p, robot=r,
                                      rulebase=rb).wl


def _world(c: Any, jw: Any, n: int, rb: Any, controller: str) -> Callable[[], Any]:
    p, r = _params(c, controller), c.RobotParams()
    rng = np.random.default_rng(0)
    side = 20.0 * np.sqrt(n / 21)
    q = np.column_stack([rng.uniform(-side, side, (n, 2)), rng.uniform(-3, 3, n)])
    w = rng.uniform(-0.3, 0.3, (n, 2))
    ring = np.arange(n)
    wk = jw.WorldKernel(phi=np.linspace(-np.pi, np.pi, n, endpoint=False),
                        prev=np.roll(ring, 1), nxt=np.roll(ring, -1), valid=np.ones(n, bool),
                        params=p, robot=r, rulebase=rb, sensor_range=4.0, dt=0.05)
    shape = c.shape_state(c.get_scenario("S2").schedule, 30.0)
    grid = wk.grid(q) if n > 256 else None
    return lambda: wk.step(q, w, shape, grid=grid).wheels


def _time(old: Callable[[], Any], new: Callable[[], Any], blocks: int, calls: int) -> str:
    a, b = np.asarray(old()), np.asarray(new())
    if not np.allclose(a, b, rtol=1e-9, atol=1e-9):
        raise SystemExit(f"ab_hosts: error: the two trees' wheels differ by {np.max(abs(a - b))}")
    t: dict[str, list[float]] = {"old": [], "new": []}
    for _ in range(blocks):
        for tag, fn in (("old", old), ("new", new)):
            t0 = time.process_time()
            for _ in range(calls):
                fn()
            t[tag].append((time.process_time() - t0) / calls * 1e6)
    ratio = statistics.median(y / x for x, y in zip(t["old"], t["new"], strict=True))
    return (f"old {statistics.median(t['old']):.1f} us, new {statistics.median(t['new']):.1f} us; "
            f"new/old {ratio:.3f} (median of {blocks} blocks), best/best "
            f"{min(t['new']) / min(t['old']):.3f}")


def main(argv: list[str] | None = None) -> None:
    """``python -m swarm_agent.bench.ab_hosts [REV] [--tree DIR] [--blocks N]``."""
    ap = argparse.ArgumentParser(prog="python -m swarm_agent.bench.ab_hosts")
    ap.add_argument("rev", nargs="?", default="main", help="git revision of the old tree")
    ap.add_argument("--tree", type=Path, default=None, help="an old checkout instead of a revision")
    ap.add_argument("--blocks", type=int, default=41)
    ap.add_argument("--controller", choices=("paper", "default"), default="paper",
                    help="the preset both trees run (default: paper, the law both trees share)")
    args = ap.parse_args(argv)
    import swarm_agent.core as new
    from swarm_agent.rulebase_io import load_rulebase
    from world_sim import jit_world

    rb = load_rulebase()
    with old_core(None if args.tree else args.rev, args.tree) as old:
        rb_old = old.RuleBase.from_dict(rb.to_dict())
        for name, gains, obstacle in (("controller_step_us", "fuzzy", True),
                                      ("controller_step_us_free", "fuzzy", False),
                                      ("controller_step_us_fixed", "fixed", True)):
            print(f"{name}: " + _time(_agent(old, gains, obstacle, rb_old, args.controller),
                                      _agent(new, gains, obstacle, rb, args.controller),
                                      args.blocks, 200))
        if not new.jit.available():
            return
        os.environ["SWARM_JIT"] = "1"
        old_jw = importlib.import_module(f"{OLD_PACKAGE}.jit_world")
        for n, blocks, calls in ((21, args.blocks, 200), (10000, max(args.blocks // 4, 3), 3)):
            print(f"world_step_jit_{n}: " + _time(_world(old, old_jw, n, rb_old, args.controller),
                                                  _world(new, jit_world, n, rb, args.controller),
                                                  blocks, calls))


if __name__ == "__main__":
    main()
