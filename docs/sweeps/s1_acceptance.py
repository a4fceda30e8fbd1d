"""Issue 28's acceptance sweep: S1 over many seeds, numpy or numba, one line per seed.

Each seed runs as ``swarm sim S1 --seed K [--robots N] [--jit]`` would (a team of another
size than 21 grows the shape as ``swarm sim`` does, ``--spacing auto``) and prints the
team's Table 1 abs error, the worst robot's, the saturation events, the colliding pairs and
the minimum separation; a seed fails unless abs < 10 mm, every robot < 50 mm, 0 saturation
events, 0 collisions and min separation >= 0.5 m. ``--out`` keeps every row as JSON.

    python docs/sweeps/s1_acceptance.py --seeds 0-199 [--jit] [--robots 50] --out rows.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any


def run(seed: int, robots: int, jit: bool, changes: dict[str, Any], duration: float,
        controller: str, scenario: str) -> tuple[Any, dict[str, Any]]:
    """Run one seed as ``swarm sim`` would; its log and its summary."""
    os.environ["SWARM_JIT"] = "1" if jit else "0"
    from swarm_agent.cli.sim_settings import _scaled
    from swarm_agent.core import RobotParams, get_scenario
    from swarm_agent.core.params import controller_preset
    from swarm_agent.rulebase_io import load_rulebase
    from world_sim import engine
    from world_sim.backends import BackendTeam, default_specs, parse_backends
    from world_sim.summary import summarize

    robot = RobotParams()
    sc = get_scenario(scenario)
    if robots != sc.robots:
        sc, _ = _scaled(sc, robots, "auto", robot)
    params = controller_preset(controller, **changes)
    dur = duration or sc.duration
    specs = default_specs(sc) if robots == sc.robots else []  # a reading's backend, as swarm sim
    team = BackendTeam(parse_backends(specs, robots), robot=robot, seed=seed)
    q0 = engine.initial_poses(sc, robots, seed=seed, robot=robot)
    log = engine.simulate(sc, robots=robots, duration=dur, dt=0.05, seed=seed, params=params,
                          robot=robot, rulebase=load_rulebase(), q0=q0, backends=team)
    s = summarize(log, scenario=sc, robots=robots, duration=dur, dt=0.05, seed=seed,
                  params=params, robot=robot)
    return log, s


def one(job: tuple[int, int, bool, dict[str, Any], float, str, str]) -> dict[str, Any]:
    """Run one seed; the row of figures."""
    import numpy as np

    t0 = time.time()
    _, s = run(*job)
    seed = job[0]
    per = s["per_robot"]["abs_error_mm"]
    return {"seed": seed, "abs": s["table1"]["abs_error_mm"], "maxr": max(per),
            "worst": int(np.argmax(per)), "sat": s["saturation_events"], "col": s["collisions"],
            "sep": s["min_separation_m"], "trav": s["table1"]["travelled_mm"],
            "wall": time.time() - t0, "t1": s["table1"]}


def ok(r: dict[str, Any]) -> bool:
    """Issue 28's acceptance of one seed."""
    return (r["abs"] < 10 and r["maxr"] < 50 and r["sat"] == 0 and r["col"] == 0
            and r["sep"] >= 0.5)


def parse_changes(items: list[str]) -> dict[str, Any]:
    """``NAME=VALUE`` settings (floats, ``true``/``false``) as a dict."""
    changes: dict[str, Any] = {}
    for item in items:
        k, v = item.split("=")
        changes[k] = (v == "true") if v in ("true", "false") else float(v)
    return changes


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return out


def main() -> None:
    """Parse the flags, run the seeds, print a line each and the failures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-19", help="e.g. 0-199 or 12,33,34")
    ap.add_argument("--robots", type=int, default=21)
    ap.add_argument("--jit", action="store_true")
    ap.add_argument("--param", action="append", default=[], help="NAME=VALUE (floats, true/false)")
    ap.add_argument("--duration", type=float, default=0.0, help="s; 0: the preset's")
    ap.add_argument("--controller", default="default")
    ap.add_argument("--scenario", default="S1")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    changes = parse_changes(a.param)
    jobs = [(s, a.robots, a.jit, changes, a.duration, a.controller, a.scenario)
            for s in _seeds(a.seeds)]
    rows = []
    with ProcessPoolExecutor(a.workers) as ex:
        for r in ex.map(one, jobs):
            flag = "" if ok(r) else "  <-- FAIL"
            print(f"seed {r['seed']:3d} abs {r['abs']:9.2f} maxr {r['maxr']:9.1f} (r{r['worst']}) "
                  f"sat {r['sat']} col {r['col']} sep {r['sep']:.3f} trav {r['trav']:.0f} "
                  f"wall {r['wall']:.1f}{flag}", flush=True)
            rows.append(r)
    bad = [r["seed"] for r in rows if not ok(r)]
    print("FAILED", len(bad), bad)
    if a.out:
        a.out.write_text(json.dumps(rows))


if __name__ == "__main__":
    main()
