"""Issue 28's seed-0 line: Table 1 rows of one seed under variants of the default law.

Each variant is a list of ``NAME=VALUE`` settings (comma-separated; ``default`` for none,
``off`` for issue 28's six switches off, which is the law of aea3b5d). Every row is set
against the ``off`` row of the same scenario and seed, run first: travel within +-2 %, abs
error within +-1 mm and the four wheel extremes within +-15 % of it is the line of issue 28.
``--per-robot`` adds each robot's wheel minima, the figures the team's minima average.

    python docs/sweeps/seed0_rows.py --scenario S1 --jit default approach_gain=0 \\
        deadlock_turn=0 --per-robot
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from s1_acceptance import parse_changes, run

KEYS = ("vL_min_mm_s", "vL_max_mm_s", "vR_min_mm_s", "vR_max_mm_s", "travelled_mm")
OFF = ("deadlock_turn=0,approach_gain=0,headway_cap=false,detour_moving_side=false,"
       "reach_period=0,deadlock_commit=false")


def row(name: str, log: Any, s: dict[str, Any], ref: dict[str, Any]) -> str:
    """One variant's Table 1 row against ``ref``, and whether it meets the line.

    The row ends with the robots that reverse at more than 1 m/s on a wheel: the team's
    wheel minima average a bimodal figure, and these robots make it.
    """
    t, r = s["table1"], ref["table1"]
    rel = [t[k] / r[k] - 1.0 if r[k] else 0.0 for k in KEYS]
    dabs = t["abs_error_mm"] - r["abs_error_mm"]
    ok = all(abs(x) <= 0.15 for x in rel[:4]) and abs(rel[4]) <= 0.02 and abs(dabs) <= 1.0
    vals = " ".join(f"{t[k]:.1f}" for k in KEYS)
    hard = [i for i in range(log.wheels.shape[1]) if log.wheels[:, i, :].min() < -1.0]
    pct = " ".join(f"{100 * x:+.1f}%" for x in rel)
    return (f"{name}: {vals} abs {t['abs_error_mm']:.2f} | {pct} abs {dabs:+.2f} mm | "
            f"sat {s['saturation_events']} col {s['collisions']} sep {s['min_separation_m']:.3f} | "
            f"{'meets' if ok else 'MISSES'} | {len(hard)} below -1 m/s: {hard}")


def main() -> None:
    """Run the ``off`` reference and every variant; print a row each."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="*", default=["default"])
    ap.add_argument("--scenario", default="S1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jit", action="store_true")
    ap.add_argument("--per-robot", action="store_true")
    a = ap.parse_args()
    done: list[tuple[str, Any, dict[str, Any]]] = []
    for name in ["off", *a.variants]:
        text = {"off": OFF, "default": ""}.get(name, name)
        changes = parse_changes(text.split(",") if text else [])
        log, s = run(a.seed, _robots(a.scenario), a.jit, changes, 0.0, "default", a.scenario)
        done.append((name, log, s))
        print(row(name, log, s, done[0][2]), flush=True)
    if a.per_robot:
        print("per robot: vL min / vR min, mm/s, for " + ", ".join(n for n, _, _ in done))
        for i in range(done[0][1].wheels.shape[1]):
            cells = [f"{1e3 * log.wheels[:, i, 0].min():7.1f} / {1e3 * log.wheels[:, i, 1].min():7.1f}"
                     for _, log, _ in done]
            print(f"  r{i:2d}  " + " | ".join(cells))


def _robots(scenario: str) -> int:
    from swarm_agent.core import get_scenario

    return get_scenario(scenario).robots


if __name__ == "__main__":
    main()
