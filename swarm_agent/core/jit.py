"""Optional compiled back-end: the float kernel of :mod:`.kernel_float` through numba.

numba is an optional dependency (``pip install 'nsb-swarm[jit]'``). When it is importable
and :func:`enabled` says so, the in-process simulator runs a team as a compiled loop of the
one-robot kernel instead of numpy columns. The text compiled is the generated float kernel
(itself generated from :mod:`.kernel`), with three substitutions numba needs:

* the parameters (frozen dataclasses) are passed as namedtuples of their scalar fields;
* the rule base is passed as a tuple of arrays, evaluated by :func:`_fuzzy_pair`, the same
  arithmetic as :meth:`.fuzzy.RuleBase.evaluate_scalar_pair` with the 64 x 36 product as a
  loop (so results agree with the Python kernel to rounding, not bit for bit);
* every function of the step (``kernel_float.FUNCTIONS``) and the header's helper
  ``exp_capped`` are compiled too, with the generated module's public names as globals.

Two entry points run it over a team: :func:`team_step` on inputs the caller sanitised (the
controller's ``control_step``), and :class:`WorldKernel`, the whole world step of an
all-``ideal`` team in one call (sensing over all robots or from a grid of cells, the input
rule, the kernel, the ideal backend's arc; ``world_sim/step_compiled.py``).

Compiled code is cached on disk (numba's ``cache=True``, in ``__pycache__`` or
``NUMBA_CACHE_DIR``); the first run compiles, which ``swarm bench`` measures
(``jit_compile_s``, ``jit_load_s``). Importing numba costs about 65 MB of memory, so the
agent process never does it unless asked (``SWARM_JIT=1``).

``SWARM_JIT=1`` (or ``swarm sim --jit``) turns it on for teams (``n > 1``); unset or ``0``,
the numpy back-end runs, which is the reference for every figure in ``docs/results.md``.
Division by zero and overflow follow numpy's rules (``error_model="numpy"``): they give
inf or NaN, which the saturation guard turns into a stop flagged invalid.
"""

from __future__ import annotations

import collections
import dataclasses
import importlib.util
import itertools
import math
import os
import types
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from . import fuzzy, kernel_float
from .fuzzy import RuleBase, clip_input, error_grades, wheel_grades
from .params import ControllerParams, RobotParams
from .records import Diagnostics, unpack_outputs
from .sanitize import STOP_SHAPE, shape_finite
from .shapes import ShapeState

__all__ = ["WorldKernel", "WorldOut", "available", "enabled", "supports", "team_step"]

Array = NDArray[np.float64]
#: Columns of the float output of :func:`team_step`.
FLOAT_COLS = 21
#: Columns of the flag output: task1_active, saturated, invalid, gain_bounded.
FLAG_COLS = 4


def available() -> bool:
    """Whether numba can be imported (without importing it)."""
    return importlib.util.find_spec("numba") is not None


def enabled(default: bool) -> bool:
    """Whether to use the compiled back-end: ``SWARM_JIT`` if set, else ``default`` and numba present."""
    v = os.environ.get("SWARM_JIT", "").strip().lower()
    if v in ("0", "false", "no", "off"):
        return False
    if v in ("1", "true", "yes", "on"):
        if not available():
            raise RuntimeError("SWARM_JIT=1 but numba is not installed: pip install 'nsb-swarm[jit]'")
        return True
    if v:
        raise ValueError(f"SWARM_JIT must be 0 or 1, got {v!r}")
    return default and available()


def supports(rulebase: RuleBase | None) -> bool:
    """Whether the compiled kernel can evaluate this rule base (both systems on one wheel universe)."""
    return rulebase is None or rulebase.tables() is not None


def _add_rule(a: Any, w: float, M: Array, r: int, c: int) -> Any:
    """``a[j] + w * M[r, c + j]`` for the 18 outputs of one block: one rule's consequent.

    The 18 sums of a block as one tuple (registers) rather than a scratch array: numba's
    arrays carry no no-alias information, so ``o[c] += w * M[r, c]`` loads and stores
    ``o`` at every product; the tuple lets LLVM keep and vectorise them. The same products
    and the same sums in the same order: the same bits.
    """
    return (
            a[0] + w * M[r, c + 0],
            a[1] + w * M[r, c + 1],
            a[2] + w * M[r, c + 2],
            a[3] + w * M[r, c + 3],
            a[4] + w * M[r, c + 4],
            a[5] + w * M[r, c + 5],
            a[6] + w * M[r, c + 6],
            a[7] + w * M[r, c + 7],
            a[8] + w * M[r, c + 8],
            a[9] + w * M[r, c + 9],
            a[10] + w * M[r, c + 10],
            a[11] + w * M[r, c + 11],
            a[12] + w * M[r, c + 12],
            a[13] + w * M[r, c + 13],
            a[14] + w * M[r, c + 14],
            a[15] + w * M[r, c + 15],
            a[16] + w * M[r, c + 16],
            a[17] + w * M[r, c + 17])


#: The 18 sums of a block before its first rule.
_ZERO18 = (0.0,) * 18


def _fuzzy_block(m: Any, b: int, de: Any, M: Array, r: int, c: int) -> Any:
    """One system's 18 sums: its 32 rules (rows ``r ..`` of ``M``) into columns ``c .. c+17``.

    ``m[b .. b+5]`` are the system's error grades, ``de`` its four wheel-pair grades; a rule
    of weight zero adds nothing and is skipped.
    """
    o = _ZERO18
    for ia in range(2):
        for ib in range(2):
            ab = m[b + ia] * m[b + 2 + ib]
            for ic in range(2):
                abc = ab * m[b + 4 + ic]
                for j in range(4):
                    wr = abc * de[j]
                    if wr != 0.0:
                        o = _add_rule(o, wr, M, r, c)
                    r += 1
    return o


def _fuzzy_pair(rb: Any, e2: Any, e3: Any, vl: float, vr: float) -> Any:
    """:meth:`RuleBase.evaluate_scalar_pair` on the tables of :func:`_rulebase_tables`.

    The paired table ``M`` is block diagonal (rows 0-31 feed columns 0-17, the first system;
    rows 32-63 columns 18-35, the second), so each rule is added to its own block only: the
    other block's products are exact zeros, whose sum would leave every value as it is.
    Each block's 18 sums are a tuple (:func:`_fuzzy_block`), the grades stay in registers.
    """
    pair, pw, wu, ww, U, PK, WD = rb
    vl, il, d0, d1 = _wheel_grades(vl, wu, pw, ww)
    vr, ir, f0, f1 = _wheel_grades(vr, wu, pw, ww)
    de = (d0 * f0, d0 * f1, d1 * f0, d1 * f1)
    v0, m0, m1 = _error_grades(e2[0], U[0], PK[0, 0], PK[0, 1], WD[0])
    v1, m2, m3 = _error_grades(e2[1], U[1], PK[1, 0], PK[1, 1], WD[1])
    v2, m4, m5 = _error_grades(e2[2], U[2], PK[2, 0], PK[2, 1], WD[2])
    v3, m6, m7 = _error_grades(e3[0], U[3], PK[3, 0], PK[3, 1], WD[3])
    v4, m8, m9 = _error_grades(e3[1], U[4], PK[4, 0], PK[4, 1], WD[4])
    v5, m10, m11 = _error_grades(e3[2], U[5], PK[5, 0], PK[5, 1], WD[5])
    m = (m0, m1, m2, m3, m4, m5, m6, m7, m8, m9, m10, m11)
    xs = (v0 / U[0], v1 / U[1], v2 / U[2], v3 / U[3], v4 / U[4], v5 / U[5])
    M = pair[il, ir]
    first, second = _fuzzy_block(m, 0, de, M, 0, 0), _fuzzy_block(m, 6, de, M, 32, 18)
    x3, x4 = vl / wu, vr / wu

    def out(o: Any, c: int, j: int) -> float:
        return (o[c] * xs[j] + o[c + 1] * xs[j + 1] + o[c + 2] * xs[j + 2] + o[c + 3] * x3
                + o[c + 4] * x4 + o[c + 5])

    return ((out(first, 0, 0), out(first, 6, 0), out(first, 12, 0)),
            (out(second, 0, 3), out(second, 6, 3), out(second, 12, 3)))


def _team(q: Array, wheels: Array, phi: Array, qp: Array, php: Array, pv: Array, qn: Array,
          phn: Array, nv: Array, ob: Array, present: Any, bad: Any, sh: Any, params: Any,
          robot: Any, rb: Any, fout: Array, bout: Any) -> None:
    """The one-robot kernel over a team (compiled; inputs sanitised by the caller)."""
    for i in range(q.shape[0]):
        _robot(i, q, wheels, phi, qp, php, pv, qn, phn, nv, ob, present, bad, sh, params, robot,
               rb, fout, bout)


def _robot(i: int, q: Array, wheels: Array, phi: Array, qp: Array, php: Array, pv: Array,
           qn: Array, phn: Array, nv: Array, ob: Array, present: Any, bad: Any, sh: Any,
           params: Any, robot: Any, rb: Any, fout: Array, bout: Any) -> None:
    """Robot ``i``: the kernel on its inputs, its outputs into row ``i``."""
    inp = ((q[i, 0], q[i, 1], q[i, 2]), (wheels[i, 0], wheels[i, 1]), phi[i],
           (qp[i, 0], qp[i, 1], qp[i, 2]), php[i], pv[i], (qn[i, 0], qn[i, 1], qn[i, 2]),
           phn[i], nv[i], (ob[i, 0], ob[i, 1]), present[i], bad[i])  # the fields of KernelIn
    _store(i, _kernel(inp, sh, params, robot, rb), fout, bout)


def _store(i: int, o: Any, fout: Array, bout: Any) -> None:
    """The kernel's output ``o`` into row ``i`` of the packed outputs."""
    f = fout[i]
    f[0], f[1] = o.wl, o.wr
    f[2], f[3], f[4] = o.qd
    f[5], f[6], f[7] = o.e2
    f[8], f[9], f[10] = o.e3
    f[11], f[12], f[13] = o.lam2
    f[14], f[15], f[16] = o.lam3
    f[17], f[18], f[19] = o.contrib
    f[20] = o.raw_peak
    bout[i, 0], bout[i, 1] = o.task1_active, o.saturated
    bout[i, 2], bout[i, 3] = o.invalid, o.gain_bounded


def _finite(x: float) -> bool:
    return x - x == 0.0


#: How :func:`_world` senses: the closest robots are given, over all n, or from the grid.
SENSE_GIVEN, SENSE_DENSE, SENSE_GRID = 0, 1, 2
#: Cell keys of robots whose position is not finite: sorted last, never a query's.
_NO_CELL = np.iinfo(np.int64).max


def _grid(q: Array, h: float) -> tuple[bool, float, float, int, int, Any, Any]:
    """Robots sorted by the square cell of side ``h`` they are in (compiled).

    Returns ``(ok, x0, y0, nx, ny, order, keys)``: cell ``(cx, cy)`` of the ``nx`` by
    ``ny`` box from ``(x0, y0)`` has key ``cy * nx + cx``; ``keys`` are the robots' keys sorted, ``order``
    the robots in that order. ``ok`` is false when there are no finite positions or the
    box has too many cells for 64-bit keys (the caller then senses with a k-d tree).
    """
    n = q.shape[0]
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    for i in range(n):
        x, y = q[i, 0], q[i, 1]
        if _finite(x) and _finite(y):
            x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x), max(y1, y)
    keys = np.empty(n, dtype=np.int64)
    fx, fy = (x1 - x0) / h + 1.0, (y1 - y0) / h + 1.0
    if not (x0 <= x1 and fx * fy < 2.0 ** 60):
        return False, 0.0, 0.0, 0, 0, np.empty(0, dtype=np.intp), keys
    nx, ny = int(fx), int(fy)
    for i in range(n):
        x, y = q[i, 0], q[i, 1]
        if _finite(x) and _finite(y):
            keys[i] = int((y - y0) / h) * nx + int((x - x0) / h)
        else:
            keys[i] = _NO_CELL
    order = np.argsort(keys, kind="mergesort")
    return True, x0, y0, nx, ny, order, keys[order]


def _grid_closest(i: int, q: Array, h: float, x0: float, y0: float, nx: int, ny: int,
                  order: Any, keys: Any, sensor_range: float) -> tuple[int, float, bool]:
    """Robot ``i``'s closest robot from the grid of :func:`_grid` (compiled).

    Squares of ``(2R+1)^2`` cells around the robot's own are searched for R = 1, 2, ...:
    every robot outside the square is farther than ``R h``, so the closest found is the
    closest of all once it is nearer than that, or once the square covers the box. Ties go
    to the lowest index, as ``argmin`` over all n does. Returns ``(j, d, exact)``: ``exact``
    is false when the search stopped at the sensor's range with nothing in it (``j`` is then
    no hit, and ``d`` only a bound the true distance exceeds).
    """
    x, y = q[i, 0], q[i, 1]
    if not (_finite(x) and _finite(y)):
        return -1, np.inf, True
    cx, cy = int((x - x0) / h), int((y - y0) / h)
    best, j = np.inf, -1
    R = 1
    while True:
        for row in range(max(cy - R, 0), min(cy + R, ny - 1) + 1):
            lo_key = row * nx + max(cx - R, 0)
            hi_key = row * nx + min(cx + R, nx - 1)
            t = np.searchsorted(keys, lo_key)
            while t < keys.shape[0] and keys[t] <= hi_key:
                m = order[t]
                if m != i:
                    dx = x - q[m, 0]
                    dy = y - q[m, 1]
                    d = np.sqrt(dx * dx + dy * dy)
                    if d < best or (d == best and m < j):
                        best, j = d, m
                t += 1
        reach = R * h * (1.0 - 1e-9)  # every robot outside the square is farther
        if best < reach or (nx - 1 <= R and ny - 1 <= R):  # or the square covers the box
            return j, best, True
        if reach > sensor_range:
            return -1, reach, False
        R += 1


#: Columns of :func:`_own`'s rows: the own slot (8 values), then the own error (7); the
#: scaled error ``A^-1 q_e`` a neighbour reads is columns 12-14.
OWN_COLS = 15


def _pose(q: Array, phi: Array, i: int) -> tuple[float, float, float, float, bool]:
    """Robot ``i``'s pose and slot angle under the input rule: the origin where any is not finite.

    The last value says whether they were all finite.
    """
    x, y, th, ph = q[i, 0], q[i, 1], q[i, 2], phi[i]
    if _finite(x) and _finite(y) and _finite(th) and _finite(ph):
        return x, y, th, ph, True
    return 0.0, 0.0, 0.0, 0.0, False


def _own(lo: int, hi: int, q: Array, phi: Array, sh: Any, params: Any, own: Array) -> None:
    """Rows ``lo .. hi-1`` of ``own``: each robot's own slot and scaled error (:func:`own_errors`).

    From the pose as :func:`_world` sanitises it (:func:`_pose`); a robot's neighbours read
    theirs from here only when that pose is finite, so each reads the numbers
    :func:`ring_errors` would compute for it.
    """
    rot = (math.cos(sh.rotation), math.sin(sh.rotation))
    axis = params.heading_mode == "axis"
    for i in range(lo, hi):
        x, y, th, ph, _ = _pose(q, phi, i)
        s, e = _own_errors(sh, params.scale_floor, rot, axis, (x, y, th), ph)
        r = own[i]
        r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7] = s
        r[8], r[9], r[10], r[11], r[12], r[13], r[14] = e


def _world(lo: int, hi: int, q: Array, wheels: Array, phi: Array, prev: Any, nxt: Any,
           valid: Any, ob: Array, sensing: int, grid: Any, sensor_range: float, bad_all: bool,
           sh: Any, params: Any, robot: Any, rb: Any, advance: bool, stopped: bool, dt: float,
           own: Array, fout: Array, bout: Any, q_out: Array, w_out: Array
           ) -> tuple[float, int, int, float, int]:
    """Robots ``lo .. hi-1`` of one step of an ideal team: sense, sanitise, control, move.

    The stages of :class:`world_sim.step.WorldStep` with the team's ``ideal`` backend, in
    one compiled loop: each robot's closest robot (``sensing``: :data:`SENSE_DENSE` over all
    ``n``, as :func:`~swarm_agent.core.closest_robot` on
    :func:`~swarm_agent.core.pairwise_distances`, lowest index among ties, non-finite
    distances infinite; :data:`SENSE_GRID` the same answer from the cells ``grid`` of
    :func:`_grid`; :data:`SENSE_GIVEN` the caller's ``ob``); the input rule of
    :func:`~swarm_agent.core.sanitize.sanitize`; the kernel from the ring's errors
    (:func:`kernel_ring`: the robot's own and its neighbours' rows of ``own``, filled by
    :func:`_own` for the whole team first); the command made safe as
    ``Backend._safe`` does (a non-finite row stops and is counted, then the clip) and held
    over ``dt`` on the exact arc of :func:`~swarm_agent.core.integrate_unicycle`.

    Returns the smallest distance sensed, the number of rows rejected, the number of
    robots whose grid search stopped at the sensor's range (their closest robot is farther,
    so the smallest distance is exact whenever it is within the range), and the sum and
    count of the distances to the robots sensed (the next grid's cell size).
    """
    n = q.shape[0]
    sep = np.inf
    rejected = 0
    far = 0
    near_sum, near_n = 0.0, 0
    wmax = robot.wheel_max_speed
    h, x0, y0, nx, ny, order, keys = grid
    rot = (math.cos(sh.rotation), math.sin(sh.rotation))
    for i in range(lo, hi):
        x, y, th, ph = q[i, 0], q[i, 1], q[i, 2], phi[i]
        if sensing != SENSE_GIVEN:
            if sensing == SENSE_GRID:
                j, best, exact = _grid_closest(i, q, h, x0, y0, nx, ny, order, keys,
                                               sensor_range)
                if not exact:
                    far += 1
                    best = np.inf
            else:
                best = np.inf
                j = -1
                for m in range(n):
                    if m != i:
                        dx = x - q[m, 0]
                        dy = y - q[m, 1]
                        d = np.sqrt(dx * dx + dy * dy)
                        if d < best:  # NaN and inf never are: as infinite distances
                            best = d
                            j = m
            sep = min(sep, best)
            if j >= 0 and best <= sensor_range:
                ob[i, 0], ob[i, 1] = q[j, 0], q[j, 1]
                near_sum += best
                near_n += 1
            else:
                ob[i, 0], ob[i, 1] = np.nan, np.nan
        ox, oy = ob[i, 0], ob[i, 1]
        x, y, th, ph, ok = _pose(q, phi, i)
        bad = bad_all or not ok
        vl, vr = wheels[i, 0], wheels[i, 1]
        vl = vl if _finite(vl) else 0.0
        vr = vr if _finite(vr) else 0.0
        p = prev[i]
        pv = valid[i] and _finite(q[p, 0]) and _finite(q[p, 1]) and _finite(q[p, 2]) and \
            _finite(phi[p])
        qp = (q[p, 0], q[p, 1], q[p, 2]) if pv else (x, y, th)
        php = phi[p] if pv else ph
        m = nxt[i]
        nv = valid[i] and _finite(q[m, 0]) and _finite(q[m, 1]) and _finite(q[m, 2]) and \
            _finite(phi[m])
        qn = (q[m, 0], q[m, 1], q[m, 2]) if nv else (x, y, th)
        phn = phi[m] if nv else ph
        present = _finite(ox) and _finite(oy)
        obst = (ox, oy) if present else (0.0, 0.0)
        inp = ((x, y, th), (vl, vr), ph, qp, php, 1.0 if pv else 0.0, qn, phn,
               1.0 if nv else 0.0, obst, present, bad)  # the fields of KernelIn
        r = own[i]
        a = own[p] if pv else r  # a missing neighbour: ring_errors computes the robot's own
        b = own[m] if nv else r
        ring = ((r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7]),
                (r[8], r[9], r[10], r[11], r[12], r[13], r[14]),
                (a[12], a[13], a[14]), (b[12], b[13], b[14]))
        o = _kernel_ring(inp, ring, rot, sh, params, robot, rb)
        _store(i, o, fout, bout)
        wl, wr = o.wl, o.wr
        if not (_finite(wl) and _finite(wr)):
            wl, wr = 0.0, 0.0
            rejected += 1
        wl = min(max(wl, -wmax), wmax)
        wr = min(max(wr, -wmax), wmax)
        if stopped:
            wl, wr = 0.0, 0.0
        w_out[i, 0], w_out[i, 1] = wl, wr
        x, y, th = q[i, 0], q[i, 1], q[i, 2]  # the true pose moves, sanitised or not
        if advance:
            v = 0.5 * (wl + wr)
            om = (wl - wr) / (2.0 * robot.half_axle)
            half = 0.5 * om * dt
            u = np.pi * (half / np.pi)
            if u == 0.0:
                u = _EPS
            chord = v * dt * (np.sin(u) / u)
            mid = th + half
            q_out[i, 0] = x + chord * np.cos(mid)
            q_out[i, 1] = y + chord * np.sin(mid)
            q_out[i, 2] = (th + om * dt + np.pi) % (2.0 * np.pi) - np.pi
        else:
            q_out[i, 0], q_out[i, 1], q_out[i, 2] = x, y, th
    return sep, rejected, far, near_sum, near_n


_EPS = float(np.finfo(np.float64).eps)  # np.sinc's stand-in for 0, as integrate_twist
_kernel: Any = None
_robot_c: Any = None
_world_c: Any = None
_own_c: Any = None
_kernel_ring: Any = None  # the compiled kernel_ring and own_errors, set by _compiled()
_own_errors: Any = None
_grid_c: Any = None
#: Teams at least this large are split into one slice per core, each slice run by the
#: compiled loop in its own thread (the loop releases the GIL). Smaller teams run serially.
PARALLEL_MIN = 1000
_wheel_grades: Any = wheel_grades  # replaced by their compiled versions in _compiled()
_error_grades: Any = error_grades


#: Functions of the step compiled as functions of their own (small leaves, which LLVM
#: inlines where it pays); every other one is inlined into the kernel at numba's IR level,
#: as the closures of the one-function kernel were before the split. Measured on teams of
#: 200 (docs/architecture.md): inlining these leaves too made the compiled team 15-35%
#: slower, inlining nothing 10-15% slower; this split is as fast as the one-function kernel.
_OWN_FUNCTIONS = ("kernel", "kernel_ring", "wrap", "clip", "smoothstep", "slot",
                  *kernel_float.HELPERS)


@cache
def _compiled() -> Any:
    """Compile (or load from numba's cache) the team loop; the first call takes seconds."""
    global _kernel
    import numba

    def jit(fn: Any, g: dict[str, Any], inline: Literal["never", "always"] = "never") -> Any:
        return numba.njit(cache=True, error_model="numpy", inline=inline)(
            types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__))

    kf = kernel_float
    g: dict[str, Any] = {name: getattr(kf, name) for name in kf.__all__}
    g["__name__"] = kf.__name__  # numba's cache keys on the module
    for name in (*kf.HELPERS, *kf.FUNCTIONS):
        g[name] = jit(getattr(kf, name), g, "never" if name in _OWN_FUNCTIONS else "always")
    global _wheel_grades, _error_grades
    # the globals the two grade functions read, with their helper compiled (numba's cache
    # needs the module's __name__)
    fg = {"__name__": fuzzy.__name__, "clip_input": numba.njit(cache=True)(clip_input)}
    _wheel_grades = jit(wheel_grades, fg)
    _error_grades = jit(error_grades, fg)
    global _add_rule, _fuzzy_block  # globals of _fuzzy_pair: compiled before it
    _add_rule = numba.njit(cache=True, inline="always")(_add_rule)
    _fuzzy_block = numba.njit(cache=True, inline="always")(_fuzzy_block)
    g["fuzzy_pair"] = numba.njit(cache=True, error_model="numpy")(_fuzzy_pair)
    _kernel = g["kernel"]
    global _robot_c
    mg = dict(globals())
    mg["_kernel"] = _kernel
    mg["_kernel_ring"], mg["_own_errors"] = g["kernel_ring"], g["own_errors"]
    mg["_store"] = numba.njit(cache=True, error_model="numpy")(
        types.FunctionType(_store.__code__, mg, "_store"))
    _robot_c = numba.njit(cache=True, error_model="numpy")(
        types.FunctionType(_robot.__code__, mg, "_robot"))
    mg["_robot"] = _robot_c
    mg["_finite"] = numba.njit(cache=True, inline="always")(
        types.FunctionType(_finite.__code__, mg, "_finite"))
    mg["_pose"] = numba.njit(cache=True, inline="always")(
        types.FunctionType(_pose.__code__, mg, "_pose"))
    for name in ("_grid", "_grid_closest"):
        mg[name] = numba.njit(cache=True, error_model="numpy")(
            types.FunctionType(globals()[name].__code__, mg, name))
    global _world_c, _grid_c, _own_c
    _grid_c = mg["_grid"]
    _own_c = numba.njit(cache=True, error_model="numpy", nogil=True)(
        types.FunctionType(_own.__code__, mg, "_own"))
    _world_c = numba.njit(cache=True, error_model="numpy", nogil=True)(
        types.FunctionType(_world.__code__, mg, "_world"))
    return numba.njit(cache=True, error_model="numpy", nogil=True)(
        types.FunctionType(_team.__code__, mg, "_team"))


def _threads() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@cache
def _pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=_threads(), thread_name_prefix="swarm-jit")


def _scalar_fields(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.type in ("bool", "int", "float", "str")]


# Module-level record types, so that numba's on-disk cache finds them again in a new process.
_ParamsRecord = collections.namedtuple("_ParamsRecord", _scalar_fields(ControllerParams))  # type: ignore[misc]
_RobotRecord = collections.namedtuple("_RobotRecord", _scalar_fields(RobotParams))  # type: ignore[misc]


def _as_record(obj: Any, cls: Any) -> Any:
    """A frozen dataclass as a namedtuple of its scalar fields (numba cannot take dataclasses)."""
    vals = [getattr(obj, k) for k in cls._fields]
    return cls(*(float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in vals))


@cache
def _params_record(params: ControllerParams) -> Any:
    return _as_record(params, _ParamsRecord)


@cache
def _robot_record(robot: RobotParams) -> Any:
    return _as_record(robot, _RobotRecord)


_NO_RULES = (np.zeros((3, 3, 64, 36)), np.array([-1.0, -1 / 3, 1 / 3, 1.0]), 1.0, 2 / 3,
             np.ones(6), np.tile([-1.0, 1.0], (6, 1)), np.full(6, 2.0))


#: Tables of the rule bases seen, by id (a RuleBase holds a dict, so it is not hashable).
_TABLES: dict[int, tuple[RuleBase, Any]] = {}


def _rulebase_tables(rb: RuleBase | None) -> Any:
    """The rule base as the arrays :func:`_fuzzy_pair` reads (a placeholder for None)."""
    if rb is None:
        return _NO_RULES
    hit = _TABLES.get(id(rb))
    if hit is not None and hit[0] is rb:
        return hit[1]
    tab = rb.tables()
    if tab is None:
        raise ValueError("the compiled back-end needs both TS systems on one wheel universe")
    # writeable copies: the compiled entry points are typed for writeable arrays
    t = tuple(np.array(x) if isinstance(x, np.ndarray) else x for x in tab)
    _TABLES[id(rb)] = (rb, t)
    return t


def _shape_record(s: ShapeState) -> ShapeState:
    """The shape with the field types the compiled kernel was compiled for."""
    return ShapeState(float(s.t), float(s.a), float(s.b), float(s.m), float(s.star_offset),
                      int(s.star_lobes), (float(s.center[0]), float(s.center[1])),
                      float(s.rotation), float(s.a_dot), float(s.b_dot), float(s.m_dot),
                      float(s.star_offset_dot), (float(s.center_dot[0]), float(s.center_dot[1])),
                      float(s.rotation_rate))


def team_step(q: Array, wheels: Array, phi: Array, qp: Array, php: Array, pv: Array, qn: Array,
              phn: Array, nv: Array, ob: Array, present: Any, bad: Any, shape: ShapeState,
              params: ControllerParams, robot: RobotParams,
              rulebase: RuleBase | None) -> tuple[Array, Any]:
    """The compiled kernel on a sanitised team; ``(floats (n, 21), flags (n, 4))``."""
    if params.gains == "fuzzy" and rulebase is None:
        raise ValueError("gains='fuzzy' needs a rulebase")
    n = q.shape[0]
    fout = np.empty((n, FLOAT_COLS))
    bout = np.empty((n, FLAG_COLS), dtype=np.bool_)
    arrays = (np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(wheels, dtype=float),
              np.ascontiguousarray(phi, dtype=float), np.ascontiguousarray(qp, dtype=float),
              np.ascontiguousarray(php, dtype=float), np.ascontiguousarray(pv, dtype=float),
              np.ascontiguousarray(qn, dtype=float), np.ascontiguousarray(phn, dtype=float),
              np.ascontiguousarray(nv, dtype=float), np.ascontiguousarray(ob, dtype=float),
              np.ascontiguousarray(present, dtype=np.bool_),
              np.ascontiguousarray(bad, dtype=np.bool_))
    P, R = _params_record(params), _robot_record(robot)
    key = (type(P), tuple(map(type, P)), tuple(map(type, R)), tuple(a.ndim for a in arrays),
           all(a.flags.writeable for a in arrays))
    rest = (_shape_record(shape), P, R, _rulebase_tables(rulebase))
    k = _threads() if n >= PARALLEL_MIN else 1
    if k <= 1:
        _call((*arrays, *rest, fout, bout), key)
        return fout, bout
    _call((*(a[:1] for a in arrays), *rest, fout[:1], bout[:1]), key)  # compiled before the threads
    cuts = [n * j // k for j in range(k + 1)]
    jobs = [_pool().submit(_call, (*(a[lo:hi] for a in arrays), *rest, fout[lo:hi], bout[lo:hi]),
                           key) for lo, hi in itertools.pairwise(cuts)]
    for job in jobs:
        job.result()
    return fout, bout


#: Compiled entry points by the argument types they were compiled for (see :func:`_call`).
_ENTRY: dict[Any, Any] = {}


def _call(args: tuple[Any, ...], key: Any) -> None:
    """Call the compiled team loop, skipping numba's per-call type resolution when it can.

    numba's dispatcher types every argument on every call, which for the three namedtuples
    costs more than the 21 robots' arithmetic. Every argument here is built by
    :func:`team_step` with fixed types (C-contiguous float or bool arrays, the records), so
    the entry point compiled for the first call's types is reused for calls whose record
    field types match; anything else goes through the dispatcher.
    """
    ep = _ENTRY.get(key)
    if ep is not None:
        ep(*args)
        return
    fn = _compiled()
    fn(*args)  # compiles, or loads numba's cache, for these types
    if key[-1]:  # writeable arrays only (a read-only array has a numba type of its own)
        sig = tuple(fn.typeof_pyval(a) for a in args)
        ov = fn.overloads.get(sig)
        if ov is not None:
            _ENTRY[key] = ov.entry_point


class WorldOut(NamedTuple):
    """What one :meth:`WorldKernel.step` gives back.

    Attributes
    ----------
    wheels : ndarray of shape (n, 2)
        The commands, as :func:`~swarm_agent.core.control_step` returns them.
    diag : Diagnostics
        The controller's diagnostics.
    obstacle : ndarray of shape (n, 2)
        What each robot sensed (NaN where none).
    separation : float
        Smallest distance sensed in the step (inf when the obstacles were given).
    far : int
        Robots whose grid search ended at the sensor's range: ``separation`` is exact when
        it is within the range or ``far`` is 0, else only a bound.
    q_next, w_next : ndarray
        Poses after the step and the commands applied over it.
    rejected : int
        Commands that were not finite (a stop was applied instead).
    """

    wheels: Array
    diag: Diagnostics
    obstacle: Array
    separation: float
    far: int
    q_next: Array
    w_next: Array
    rejected: int


#: First cell of the sensing grid, m; after each step it is 1.5 times the mean distance
#: sensed (the answers do not depend on it, only the time).
GRID_CELL = 1.25
_NO_GRID = (1.0, 0.0, 0.0, 1, 1, np.empty(0, dtype=np.intp), np.empty(0, dtype=np.int64))


class WorldKernel:
    """One compiled call a step for a team of ``ideal`` robots: sense, control and move.

    Set up once per run with what does not change over it (the ring, the settings); each
    :meth:`step` then runs :func:`_world` over the team, in one slice per core from
    :data:`PARALLEL_MIN` robots. The in-process simulator uses it when the team is all
    ``ideal`` (``world_sim/step_compiled.py``); everything else goes through
    :func:`team_step`.

    Parameters
    ----------
    phi : ndarray of shape (n,)
        Slot angles.
    prev, nxt : ndarray of shape (n,) of int
        Ring neighbours.
    valid : ndarray of shape (n,) of bool
        Whether each robot has neighbours.
    params, robot : ControllerParams, RobotParams
        Settings.
    rulebase : RuleBase or None
        TS rule base (``gains="fuzzy"`` needs one the compiled kernel supports).
    sensor_range, dt : float
        Range of the emulated sensor, m, and the step, s.
    """

    def __init__(self, *, phi: Array, prev: Any, nxt: Any, valid: Any,
                 params: ControllerParams, robot: RobotParams, rulebase: RuleBase | None,
                 sensor_range: float, dt: float) -> None:
        if params.gains == "fuzzy" and rulebase is None:
            raise ValueError("gains='fuzzy' needs a rulebase")
        n = len(phi)
        self.n = n
        self._ring = (np.array(phi, dtype=float), np.array(prev, dtype=np.intp),
                      np.array(nxt, dtype=np.intp), np.array(valid, dtype=np.bool_))
        for a in self._ring:
            if a.shape != (n,):
                raise ValueError(f"ring arrays must have shape ({n},), got {a.shape}")
        self._P, self._R = _params_record(params), _robot_record(robot)
        self._rb = _rulebase_tables(rulebase)
        self.sensor_range, self.dt = float(sensor_range), float(dt)
        #: Side of the sensing grid's cells, m (any side gives the same answers): first
        #: :data:`GRID_CELL` (a quarter of the range if that is less), then adapted.
        self.cell = min(GRID_CELL, self.sensor_range / 4.0) if self.sensor_range > 0 else 1.0
        self._entry: Any = None

    def grid(self, q: Array) -> Any:
        """The cells :meth:`step` senses from (:func:`_grid`), or None.

        None where they cannot be made (no finite position, or a box too large for 64-bit
        cell keys): the caller then senses the team itself and gives the obstacles.
        """
        _compiled()
        q = np.ascontiguousarray(q, dtype=float)
        ok, x0, y0, nx, ny, order, keys = _grid_c(q, self.cell)
        return (self.cell, x0, y0, nx, ny, order, keys) if ok else None

    def step(self, q: Array, wheels: Array, shape: ShapeState, *, obstacle: Array | None = None,
             grid: Any = None, advance: bool = True, stopped: bool = False) -> WorldOut:
        """One step from poses ``q`` (n, 3) and measured ``wheels`` (n, 2).

        Each robot's closest robot comes from ``obstacle`` (n, 2), NaN where none, when it
        is given; else from the cells ``grid`` of :meth:`grid`; else over all ``n`` robots.
        ``advance`` false holds the poses (the last sample); ``stopped`` zeroes every
        command applied.
        """
        n = self.n
        _compiled()  # sets up the grid's and the step's compiled functions
        q = np.ascontiguousarray(q, dtype=float)
        wheels = np.ascontiguousarray(wheels, dtype=float)
        if obstacle is not None:
            sensing, ob = SENSE_GIVEN, np.array(obstacle, dtype=float)
        else:
            sensing, ob = (SENSE_DENSE if grid is None else SENSE_GRID), np.empty((n, 2))
        bad_all = not shape_finite(shape)
        sh = _shape_record(STOP_SHAPE if bad_all else shape)
        fout = np.empty((n, FLOAT_COLS))
        bout = np.empty((n, FLAG_COLS), dtype=np.bool_)
        q_out, w_out = np.empty((n, 3)), np.empty((n, 2))
        own = np.empty((n, OWN_COLS))
        phi, prev, nxt, valid = self._ring
        head: tuple[Any, ...] = (q, phi, sh, self._P, own)
        tail: tuple[Any, ...] = (
            q, wheels, phi, prev, nxt, valid, ob, sensing, grid or _NO_GRID, self.sensor_range,
            bad_all, sh, self._P, self._R, self._rb, bool(advance), bool(stopped), self.dt,
            own, fout, bout, q_out, w_out)
        k = _threads() if n >= PARALLEL_MIN else 1
        if self._entry is None:
            self._entry = (_entry_point(_own_c, head), _entry_point(_world_c, tail))
        own_ep, ep = self._entry
        if k <= 1:
            own_ep(0, n, *head)
            sep, rejected, far, near_sum, near_n = ep(0, n, *tail)
        else:
            cuts = list(itertools.pairwise([n * j // k for j in range(k + 1)]))
            for job in [_pool().submit(own_ep, lo, hi, *head) for lo, hi in cuts]:
                job.result()  # every row of own before any robot reads its neighbours'
            parts = [job.result() for job in [_pool().submit(ep, lo, hi, *tail)
                                              for lo, hi in cuts]]
            sep = min(p[0] for p in parts)
            rejected, far = sum(p[1] for p in parts), sum(p[2] for p in parts)
            near_sum, near_n = sum(p[3] for p in parts), sum(p[4] for p in parts)
        if grid is not None and near_n:
            # Any cell gives the same answers; one about 1.5 mean closest distances wide
            # finds most robots' closest robot among the 3 x 3 cells around them.
            self.cell = min(max(1.5 * near_sum / near_n, 1e-3), max(self.sensor_range, 1e-3))
        cmd, diag = unpack_outputs(fout, bout)
        return WorldOut(cmd, diag, ob, float(sep), int(far), q_out, w_out, int(rejected))


def _entry_point(fn: Any, tail: tuple[Any, ...]) -> Any:
    """Compile (or load) ``fn`` for these types, called as ``fn(lo, hi, *tail)``; its entry point.

    As in :func:`_call`: the arguments' types are the same at every step, so numba's
    per-call typing of the records is skipped after the first step (the dispatcher itself
    where no entry point is found).
    """
    fn(0, 0, *tail)
    sig = tuple(fn.typeof_pyval(a) for a in (0, 0, *tail))
    ov = fn.overloads.get(sig)
    return ov.entry_point if ov is not None else fn
