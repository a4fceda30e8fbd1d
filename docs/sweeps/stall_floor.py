"""Issue 28's stall gate on the approach floor: a prototype, numpy and in process only.

The default's approach floor (``approach_gain``, core/deadlock.py) acts on every robot far
from its slot. This prototype gives it only to a robot that is far and does not close on
the tracked point, with the closing speed from the measured wheels,

    c = e . (v (cos theta, sin theta) - v_d) / |e|,   v = (v_L + v_R) / 2,

and ``C0 = gain_min * FAR = 0.05 1/s * 0.5 m = 0.025 m/s`` (the slowest approach the TS
gains command at the floor's edge). Two forms:

- ``--stateless``: the floor times ``smoothstep((C0 - c) / C0)``, no state;
- the default, a dwell: the floor (with its ramp in ``|e|``) latches on for a robot that has
  been more than ``2 FAR`` from the tracked point and closing slower than ``C0`` for ``T``
  seconds (``--dwell``, 20 s = ``1 / gain_min``, the TS law's slowest time constant), and
  releases within ``FAR`` of it. The state is one timer and one latch per robot, in this
  process (one team at a time): the agent, the lockstep world and numba do not carry it.

The hook: :func:`.kernel.kernel_ring` recompiled from its source with the floor's call given
the wheels, the heading and the tracked point's velocity (checked to match, else it stops).

    python docs/sweeps/stall_floor.py --rows                  # seed 0's line against aea3b5d's law
    python docs/sweeps/stall_floor.py --seeds 0-199 --out rows.json
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import sys
import textwrap
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

os.environ["SWARM_JIT"] = "0"
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from s1_acceptance import _seeds, ok, one, parse_changes, run
from seed0_rows import OFF, row

from swarm_agent.core import deadlock, kernel
from swarm_agent.core.kernel_tasks import smoothstep

DT = 0.05
C0 = 0.05 * deadlock.FAR  # gain_min * FAR, m/s
_CALL = "lam2 = approach_floor(xp, lam2=lam2, error=err, floor=params.approach_gain)"
_HOOKED = ("lam2 = approach_floor(xp, lam2=lam2, error=err, floor=params.approach_gain, "
           "wheels=wheels, frame=frame, slot_rate=(tracked[2], tracked[3]))")
STATE: dict[str, Any] = {}
CONF = {"dwell": 20.0, "stateless": False}


def reset() -> None:
    """A new team: no robot stalled or latched."""
    STATE.clear()
    STATE.update(timer=None, latch=None, ever=set(), first=None, calls=0)


def gated_floor(xp: Any, *, lam2: tuple[Any, Any, Any], error: tuple[Any, ...], floor: float,
                wheels: tuple[Any, Any], frame: tuple[Any, Any, float],
                slot_rate: tuple[Any, Any]) -> tuple[Any, Any, Any]:
    """The approach floor, given only to a stalled robot (module docstring)."""
    ex, ey = error[0], error[1]
    dist = np.sqrt(ex * ex + ey * ey)
    cth, sth, _ = frame
    v = 0.5 * (wheels[0] + wheels[1])
    closing = ((ex * (v * cth - slot_rate[0]) + ey * (v * sth - slot_rate[1]))
               / np.maximum(dist, deadlock.FAR))
    far = smoothstep(xp, (dist - deadlock.FAR) / deadlock.FAR)
    STATE["calls"] += 1
    if CONF["stateless"]:
        gate = smoothstep(xp, (C0 - closing) / C0)
    else:
        if STATE["timer"] is None or STATE["timer"].shape != dist.shape:
            STATE["timer"] = np.zeros(dist.shape)
            STATE["latch"] = np.zeros(dist.shape, bool)
        stalled = (closing < C0) & (dist > 2.0 * deadlock.FAR)
        STATE["timer"] = np.where(stalled, STATE["timer"] + DT, 0.0)
        STATE["latch"] = (STATE["latch"] | (STATE["timer"] >= CONF["dwell"])) & (dist > deadlock.FAR)
        gate = STATE["latch"].astype(float)
    if np.any(gate > 0.0):
        STATE["ever"].update(int(i) for i in np.flatnonzero(gate > 0.0))
        if STATE["first"] is None:
            STATE["first"] = round(STATE["calls"] * DT, 2)
    low = floor * far * gate
    return (np.maximum(lam2[0], low), np.maximum(lam2[1], low), np.maximum(lam2[2], low))


def hook() -> None:
    """Recompile :func:`.kernel.kernel_ring` with the floor's call extended (module docstring)."""
    src = textwrap.dedent(inspect.getsource(kernel.kernel_ring))
    if src.count(_CALL) != 1:
        raise SystemExit("kernel_ring's approach_floor call changed; update stall_floor.py")
    ns = dict(vars(kernel))
    ns["approach_floor"] = gated_floor
    exec(compile(src.replace(_CALL, _HOOKED), kernel.__file__, "exec"), ns)
    kernel.kernel_ring = ns["kernel_ring"]


def job(args: tuple[int, int]) -> dict[str, Any]:
    """One seed of S1 under the gate; its acceptance row with the robots the gate reached."""
    seed, robots = args
    reset()
    r = one((seed, robots, False, {}, 0.0, "default", "S1"))
    r.update(gated=sorted(STATE["ever"]), first_gate_s=STATE["first"])
    return r


def main() -> None:
    """Seed 0's row against the six switches off (``--rows``) or a sweep over seeds."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", action="store_true")
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--robots", type=int, default=21)
    ap.add_argument("--dwell", type=float, default=CONF["dwell"])
    ap.add_argument("--stateless", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()
    CONF.update(dwell=a.dwell, stateless=a.stateless)
    name = "stateless" if a.stateless else f"dwell {a.dwell:g} s"
    if a.rows:
        off_log, ref = run(0, 21, False, parse_changes(OFF.split(",")), 0.0, "default", "S1")
        print(row("off", off_log, ref, ref))
        hook()
        reset()
        log, s = run(0, 21, False, {}, 0.0, "default", "S1")
        print(row(name, log, s, ref), "| gated", sorted(STATE["ever"]), "from", STATE["first"], "s |",
              STATE["calls"], "steps")
        return
    hook()
    rows = []
    with ProcessPoolExecutor(a.workers) as ex:
        for r in ex.map(job, [(s, a.robots) for s in _seeds(a.seeds)]):
            print(f"seed {r['seed']:3d} abs {r['abs']:8.2f} maxr {r['maxr']:8.1f} (r{r['worst']}) "
                  f"sat {r['sat']} col {r['col']} sep {r['sep']:.3f} trav {r['trav']:.0f} "
                  f"gated {r['gated']} from {r['first_gate_s']} s{'' if ok(r) else '  <-- FAIL'}",
                  flush=True)
            rows.append(r)
    print(name, "FAILED", len([r for r in rows if not ok(r)]), [r["seed"] for r in rows if not ok(r)])
    if a.out:
        a.out.write_text(json.dumps(rows))


if __name__ == "__main__":
    main()
