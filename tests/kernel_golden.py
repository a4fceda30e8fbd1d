"""Golden digests of the control step: every host, every gain mode, both controllers.

The kernel's text may be reorganised (split per task, renamed, regenerated), but not one bit
of what it computes may change. This module runs seeded random cases (``_random_case`` of
``tests/test_kernel.py``, plus bad inputs and overflowing shapes) through each host of the
step and hashes the exact bytes of every output:

* ``one``: the agent's float path, :func:`control_step_one`, robot by robot;
* ``team``: the numpy columns of :func:`control_step` (``SWARM_JIT=0``);
* ``jit``: the numba-compiled team (``SWARM_JIT=1``), when numba is installed.

``tests/data/kernel_golden.json`` holds the digests recorded on the code before the split
(issue 14); ``tests/test_kernel_golden.py`` asserts that the current code reproduces them.
Regenerate only for a change that is meant to change the numbers::

    python tests/kernel_golden.py --write
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np
from test_kernel import _random_case

from swarm_agent.core import (
    ControllerParams,
    RobotParams,
    control_step,
    control_step_one,
)
from swarm_agent.core.fuzzy import FuzzySystem, RuleBase
from swarm_agent.core.params import controller_preset

DATA = Path(__file__).parent / "data" / "kernel_golden.json"
ROBOT = RobotParams()
N = 16  # robots per case
CASES = 3  # random cases per parameter set


def random_rulebase() -> RuleBase:
    """The seeded rule base of ``tests/conftest.py`` (same seed, same draws)."""
    from conftest import ERROR_UNIVERSE, WHEEL_UNIVERSE

    rng = np.random.default_rng(9001)

    def system() -> FuzzySystem:
        return FuzzySystem(error_universe=ERROR_UNIVERSE, wheel_universe=WHEEL_UNIVERSE,
                           coefficients=rng.uniform(-1.0, 2.0, size=(128, 3, 6)))

    return RuleBase(lambda2=system(), lambda3=system(), meta={"source": "tests, random"})


def param_sets() -> dict[str, ControllerParams]:
    """Every gain mode x composition x heading x gain bound, on both controllers.

    The ``*-identified`` sets run the shipped (identified) rule base, the others the random one.
    """
    out = {"default-identified": controller_preset("default"),
           "paper-identified": controller_preset("paper")}
    for controller in ("default", "paper"):
        for gains in ("fuzzy", "fixed", "oracle"):
            for composition in ("paper", "soft"):
                for heading in ("axis", "bearing"):
                    for bound in (True, False):
                        key = f"{controller}-{gains}-{composition}-{heading}-bound{int(bound)}"
                        out[key] = controller_preset(controller, gains=gains,
                                                     composition=composition,
                                                     heading_mode=heading, gain_bound=bound)
    return out


def _cases(key: str) -> list[Any]:
    """Seeded random cases for one parameter set, with some bad inputs mixed in."""
    rng = np.random.default_rng(zlib.crc32(key.encode()))
    cases = []
    for c in range(CASES):
        inp, shape = _random_case(rng, N)
        if c == CASES - 1:  # bad inputs: own pose, neighbour, wheels, obstacle
            q, qp, wh, ob = inp.q.copy(), inp.q_prev.copy(), inp.wheels.copy(), inp.obstacle.copy()
            q[1, 0] = np.nan
            q[2, 2] = np.inf
            qp[3, 1] = np.nan
            wh[4] = [np.nan, 1e300]
            ob[5] = [np.inf, 0.0]
            inp = inp._replace(q=q, q_prev=qp, wheels=wh, obstacle=ob)
        cases.append((inp, shape))
    inp, shape = cases[0]
    cases.append((inp, shape._replace(m=1e6)))  # |cos phi|^m overflows
    cases.append((inp, shape._replace(a=math.nan)))  # a non-finite shape
    return cases


def _team_bytes(w: Any, d: Any) -> bytes:
    parts = [np.ascontiguousarray(w, dtype=float).tobytes()]
    for name in d._fields:
        a = np.asarray(getattr(d, name))
        parts.append(np.ascontiguousarray(a, dtype=bool if a.dtype == bool else float).tobytes())
    return b"".join(parts)


def _one_bytes(o: Any) -> bytes:
    floats = [o.wl, o.wr, *o.qd, *o.e2, *o.e3, *o.lam2, *o.lam3, *o.contrib, o.raw_peak]
    flags = [o.task1_active, o.saturated, o.invalid, o.gain_bounded]
    return (np.array([float(v) for v in floats]).tobytes()
            + np.array([bool(v) for v in flags]).tobytes())


def _run_one(inp: Any, shape: Any, params: ControllerParams, rb: RuleBase | None) -> bytes:
    parts = []
    for i in range(inp.q.shape[0]):
        o = control_step_one(
            inp.q[i], inp.wheels[i], inp.phi[i],
            (inp.q_prev[i], inp.phi_prev[i]) if inp.prev_valid[i] else None,
            (inp.q_next[i], inp.phi_next[i]) if inp.next_valid[i] else None,
            None if np.isnan(inp.obstacle[i, 0]) else inp.obstacle[i], shape,
            params=params, robot=ROBOT, rulebase=rb)
        parts.append(_one_bytes(o))
    return b"".join(parts)


def _run_team(inp: Any, shape: Any, params: ControllerParams, rb: RuleBase | None,
              jit: bool) -> bytes:
    old = os.environ.get("SWARM_JIT")
    os.environ["SWARM_JIT"] = "1" if jit else "0"
    try:
        w, d = control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb)
    finally:
        if old is None:
            del os.environ["SWARM_JIT"]
        else:
            os.environ["SWARM_JIT"] = old
    return _team_bytes(w, d)


def hosts() -> tuple[str, ...]:
    from swarm_agent.core import jit

    return ("one", "team", "jit") if jit.available() else ("one", "team")


def digests(only: tuple[str, ...] | None = None) -> dict[str, str]:
    """``{"<param set>/<host>": sha256}`` of the outputs on every case, current code."""
    from swarm_agent.rulebase_io import load_rulebase

    rb, shipped = random_rulebase(), load_rulebase()
    out = {}
    with np.errstate(all="ignore"):
        for key, params in param_sets().items():
            rule = (shipped if key.endswith("identified") else rb) if params.gains == "fuzzy" else None
            cases = _cases(key)
            for host in only or hosts():
                h = hashlib.sha256()
                for inp, shape in cases:
                    if host == "one":
                        h.update(_run_one(inp, shape, params, rule))
                    else:
                        h.update(_run_team(inp, shape, params, rule, host == "jit"))
                out[f"{key}/{host}"] = h.hexdigest()
    return out


def main(argv: list[str]) -> int:
    got = digests()
    if "--write" in argv:
        DATA.parent.mkdir(exist_ok=True)
        DATA.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        print(f"wrote {len(got)} digests to {DATA}")
        return 0
    want = json.loads(DATA.read_text())
    bad = sorted(k for k in got if want.get(k) != got[k])
    print(f"{len(got) - len(bad)} of {len(got)} digests equal")
    for k in bad:
        print("differs:", k)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
