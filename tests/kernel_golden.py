"""Golden outputs of the control step: every host, every gain mode, both controllers.

The kernel's text may be reorganised (split per task, renamed, rewritten for one back-end),
but what it computes may change only by rounding. This module runs seeded random cases
(``_random_case`` of ``tests/test_kernel.py``, plus bad inputs and overflowing shapes)
through each host of the step and collects every output as numbers:

* ``one``: the agent's float path, :func:`control_step_one`, robot by robot;
* ``team``: the numpy columns of :func:`control_step` (``SWARM_JIT=0``);
* ``jit``: the numba-compiled team (``SWARM_JIT=1``), when numba is installed.

``tests/data/kernel_golden.npz`` holds the outputs recorded on main at aea3b5d (the code whose
raw-byte digests every host had matched since issue 14), on an AMD EPYC with AVX-512 and
numpy 2.4.6; re-recorded for issue 28 (the default controller's deadlock resolution, which
changes the ``default-*`` sets on purpose) after checking that all 750 arrays of the
``paper-*`` sets still matched the old recording within the tolerance. The
``*-position_first-*`` sets were added for issue 27 at 9789dce (``--add``: the other arrays
kept as they were), recorded from the generic oracle (``core/reference.py``) that ran that
composition then, before the one kernel text took it over and the oracle left the core;
when issue 28's deadlock_commit and reach_period joined the default law, the position_first
sets were recorded again with ``--add`` from the one kernel text (its ``paper-*`` arrays,
510, matched the oracle's recording within the tolerance; the 210 ``default-*`` ones changed
on purpose).
``tests/test_kernel_golden.py`` compares the current code with them to a stated tolerance,
not byte for byte: numpy picks its SIMD loops for ``exp``, ``log``, ``arctan2`` and ``**``
by CPU at import, OpenBLAS its dgemm kernel, numba its LLVM target, so the last bits
of an output depend on the machine (``NPY_DISABLE_CPU_FEATURES`` shows it on one machine; CI
runs these tests both ways). Flags (task 1 active, saturated, invalid, bounded) must match
exactly, and so must where the outputs are NaN. Regenerate only for a change that is meant to
change the numbers::

    python tests/kernel_golden.py --write

``--add`` records only the arrays the file does not hold yet (a new parameter set), and
keeps every recorded one.
"""

from __future__ import annotations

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

DATA = Path(__file__).parent / "data" / "kernel_golden.npz"
ROBOT = RobotParams()
N = 16  # robots per case
CASES = 3  # random cases per parameter set
# The tolerance of a host against the recorded outputs. Measured on one AVX-512 machine with
# and without NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR": the largest difference
# of any output was about 1e-15 relative (a few ulp of exp/arctan2 fed through the step).
RTOL = 1e-12
ATOL = 1e-12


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
            for composition in ("paper", "soft", "position_first"):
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


def _team_arrays(w: Any, d: Any) -> tuple[np.ndarray, np.ndarray]:
    """Every output of a team step: its floats as one vector, its flags as another."""
    floats = [np.asarray(w, dtype=float).ravel()]
    flags = []
    for name in d._fields:
        a = np.asarray(getattr(d, name))
        if a.dtype == bool:
            flags.append(a.ravel())
        else:
            floats.append(np.asarray(a, dtype=float).ravel())
    return np.concatenate(floats), np.concatenate(flags)


def _one_arrays(outs: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """Every output of the float path, robot by robot, as the same two vectors."""
    floats, flags = [], []
    for o in outs:
        floats.extend(float(v) for v in (o.wl, o.wr, *o.qd, *o.e2, *o.e3, *o.lam2, *o.lam3,
                                            *o.contrib, o.raw_peak))
        flags.extend(bool(v) for v in (o.task1_active, o.saturated, o.invalid, o.gain_bounded))
    return np.array(floats), np.array(flags, dtype=bool)


def _run_one(inp: Any, shape: Any, params: ControllerParams, rb: RuleBase | None) -> Any:
    outs = []
    for i in range(inp.q.shape[0]):
        outs.append(control_step_one(
            inp.q[i], inp.wheels[i], inp.phi[i],
            (inp.q_prev[i], inp.phi_prev[i]) if inp.prev_valid[i] else None,
            (inp.q_next[i], inp.phi_next[i]) if inp.next_valid[i] else None,
            None if np.isnan(inp.obstacle[i, 0]) else inp.obstacle[i], shape,
            params=params, robot=ROBOT, rulebase=rb))
    return _one_arrays(outs)


def _run_team(inp: Any, shape: Any, params: ControllerParams, rb: RuleBase | None,
              jit: bool) -> Any:
    old = os.environ.get("SWARM_JIT")
    os.environ["SWARM_JIT"] = "1" if jit else "0"
    try:
        w, d = control_step(inp, shape, params=params, robot=ROBOT, rulebase=rb)
    finally:
        if old is None:
            del os.environ["SWARM_JIT"]
        else:
            os.environ["SWARM_JIT"] = old
    return _team_arrays(w, d)


def hosts() -> tuple[str, ...]:
    from swarm_agent.core import jit

    return ("one", "team", "jit") if jit.available() else ("one", "team")


def outputs(only: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """``{"<param set>/<host>/<case>/floats|flags": array}`` on every case, current code."""
    from swarm_agent.rulebase_io import load_rulebase

    rb, shipped = random_rulebase(), load_rulebase()
    out = {}
    with np.errstate(all="ignore"):
        for key, params in param_sets().items():
            rule = (shipped if key.endswith("identified") else rb) if params.gains == "fuzzy" else None
            cases = _cases(key)
            for host in only or hosts():
                for c, (inp, shape) in enumerate(cases):
                    if host == "one":
                        fl, fg = _run_one(inp, shape, params, rule)
                    else:
                        fl, fg = _run_team(inp, shape, params, rule, host == "jit")
                    out[f"{key}/{host}/{c}/floats"] = fl
                    out[f"{key}/{host}/{c}/flags"] = fg
    return out


def load() -> dict[str, np.ndarray]:
    """The recorded outputs."""
    with np.load(DATA) as z:
        return {k: z[k] for k in z.files}


def compare(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> list[str]:
    """The entries of ``got`` that differ from ``want`` beyond the stated tolerance."""
    bad = []
    for k, g in got.items():
        w = want.get(k)
        if w is None or w.shape != g.shape:
            bad.append(f"{k}: shape {None if w is None else w.shape} != {g.shape}")
        elif k.endswith("/flags"):
            if not np.array_equal(g, w):
                bad.append(f"{k}: {int(np.count_nonzero(g != w))} flags differ")
        elif not np.array_equal(np.isnan(g), np.isnan(w)):
            bad.append(f"{k}: NaN where the recording has a number, or the reverse")
        elif not np.allclose(g, w, rtol=RTOL, atol=ATOL, equal_nan=True):
            ok = np.isfinite(g) & np.isfinite(w)
            err = np.abs(g[ok] - w[ok]) / (ATOL + RTOL * np.abs(w[ok]))
            inf_bad = int(np.count_nonzero(~ok & ~np.isnan(g) & (g != w)))
            bad.append(f"{k}: {float(err.max(initial=0.0)):.3g}x the tolerance, {inf_bad} inf differ")
    return bad


def main(argv: list[str]) -> int:
    got = outputs()
    if "--add" in argv:
        old = load()
        new = {k: v for k, v in got.items() if k not in old}
        np.savez_compressed(DATA, **old, **new)
        print(f"added {len(new)} arrays to {DATA}, kept {len(old)}")
        return 0
    if "--write" in argv:
        DATA.parent.mkdir(exist_ok=True)
        np.savez_compressed(DATA, **got)
        print(f"wrote {len(got)} arrays to {DATA}")
        return 0
    bad = compare(got, load())
    print(f"{len(got) - len(bad)} of {len(got)} arrays within rtol={RTOL:g}, atol={ATOL:g}")
    for line in bad:
        print("differs:", line)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
