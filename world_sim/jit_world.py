"""The compiled world step of an all-``ideal`` team: sense, control and move in one call.

:class:`WorldKernel` runs one step of :class:`world_sim.step.WorldStep` with the ``ideal``
backend for the whole team as compiled loops (``world_sim/step_compiled.py`` uses it):

* :func:`_own`: every robot's own slot and scaled error (:func:`.kernel_tasks.own_errors`),
  once per robot;
* :func:`_world`: each robot's closest robot (over all ``n`` robots, or from the cells of
  :func:`_grid`), the input rule (``sanitize.robot_input``), the kernel from the ring's
  errors (``kernel.kernel_ring``, the neighbours' rows read from :func:`_own`'s), and the
  ideal backend's arc (``kinematics.arc``).

Those functions are the step's one text as :func:`swarm_agent.core.jit.compiled_step`
compiles it; this module compiles the loops around them (:func:`_compiled_world`). From
:data:`swarm_agent.core.jit.PARALLEL_MIN` robots each pass runs in one slice per core, the
first pass done for every robot before the second starts.
"""

from __future__ import annotations

import itertools
import math
import sys
import types
from functools import cache
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from swarm_agent.core import jit
from swarm_agent.core.fuzzy import RuleBase
from swarm_agent.core.jit import (
    COMPILED,
    FLAG_COLS,
    FLOAT_COLS,
    PARALLEL_MIN,
    params_record,
    pool,
    robot_record,
    rulebase_tables,
    shape_record,
    threads,
)
from swarm_agent.core.params import ControllerParams, RobotParams
from swarm_agent.core.records import Diagnostics, unpack_outputs
from swarm_agent.core.sanitize import STOP_SHAPE, shape_finite
from swarm_agent.core.shapes import ShapeState

__all__ = ["GRID_CELL", "OWN_COLS", "WorldKernel", "WorldOut"]

Array = NDArray[np.float64]

# The kernel's compiled functions the loops call, bound by _compiled_world()
_kernel_ring: Any = None
_own_errors: Any = None
_store: Any = None
_robot_input: Any = None
_arc: Any = None


def _finite(x: float) -> bool:
    return math.isfinite(x)


#: How :func:`_world` senses: the closest robots are given, over all n, or from the grid.
SENSE_GIVEN, SENSE_DENSE, SENSE_GRID = 0, 1, 2
#: Cell keys of robots whose position is not finite: sorted last, never a query's.
_NO_CELL = np.iinfo(np.int64).max


def _grid(q: Array, h: float, hint: Any) -> tuple[bool, float, float, int, int, Any, Any, Any]:
    """Robots sorted by the square cell of side ``h`` they are in (compiled).

    Returns ``(ok, x0, y0, nx, ny, order, keys, rank)``: cell ``(cx, cy)`` of the ``nx`` by
    ``ny`` box from ``(x0, y0)`` has key ``cy * nx + cx``; ``keys`` are the robots' keys
    sorted, ``order`` the robots in that order and ``rank`` each robot's place in it. ``ok``
    is false when there are no finite positions or the box has too many cells for 64-bit
    keys (the caller then senses with a k-d tree).

    ``hint``, the order of the step before (or an empty array), is sorted by insertion: the
    robots move a fraction of a cell a step, so few change places (O(n) work, against
    argsort's O(n log n)); past ``4 n`` moves the sort is argsort's. Robots of one cell may
    come in any order: :func:`_grid_closest` breaks ties by index.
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
        return False, 0.0, 0.0, 0, 0, np.empty(0, dtype=np.intp), keys, keys
    nx, ny = int(fx), int(fy)
    for i in range(n):
        x, y = q[i, 0], q[i, 1]
        if _finite(x) and _finite(y):
            keys[i] = int((y - y0) / h) * nx + int((x - x0) / h)
        else:
            keys[i] = _NO_CELL
    sorted_ok = False
    if hint.shape[0] == n:
        order = hint.copy()
        sk = keys[order]
        budget = 4 * n + 64
        for t in range(1, n):
            k, m = sk[t], order[t]
            u = t
            while u > 0 and sk[u - 1] > k:
                sk[u], order[u] = sk[u - 1], order[u - 1]
                u -= 1
            sk[u], order[u] = k, m
            budget -= t - u
            if budget < 0:
                break
        sorted_ok = budget >= 0
    if not sorted_ok:
        order = np.argsort(keys, kind="mergesort")
        sk = keys[order]
    rank = np.empty(n, dtype=np.int64)
    for t in range(n):
        rank[order[t]] = t
    return True, x0, y0, nx, ny, order, sk, rank


def _seek(keys: Any, key: int, t: int) -> int:
    """The first place in the sorted ``keys`` whose key is ``key`` or more, from place ``t``.

    A galloping search out from ``t`` (a robot's own place): the cells next to a robot's
    are near its own in the order, so this takes a few steps, not ``log2 n``.
    """
    m = keys.shape[0]
    if t >= m or keys[t] >= key:  # the answer is at or before t
        step, hi = 1, t
        lo = t - 1
        while lo >= 0 and keys[lo] >= key:
            hi = lo
            lo = t - 2 * step
            step *= 2
        lo = max(lo, -1)
        # keys[lo] < key (or lo = -1), keys[hi] >= key (or hi = m)
    else:  # keys[t] < key: the answer is after t
        step, lo = 1, t
        hi = t + 1
        while hi < m and keys[hi] < key:
            lo = hi
            hi = t + 2 * step
            step *= 2
        hi = min(hi, m)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if keys[mid] >= key:
            hi = mid
        else:
            lo = mid
    return hi


def _grid_closest(i: int, q: Array, h: float, x0: float, y0: float, nx: int, ny: int,
                  order: Any, keys: Any, rank: Any, sensor_range: float) -> tuple[int, float, bool]:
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
    own = rank[i]
    R = 1
    while True:
        for row in range(max(cy - R, 0), min(cy + R, ny - 1) + 1):
            lo_key = row * nx + max(cx - R, 0)
            hi_key = row * nx + min(cx + R, nx - 1)
            t = _seek(keys, lo_key, own)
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


def _own(lo: int, hi: int, q: Array, phi: Array, sh: Any, params: Any, own: Array) -> None:
    """Rows ``lo .. hi-1`` of ``own``: each robot's own slot and scaled error (:func:`own_errors`).

    From the pose as :func:`_world` sanitises it (the input rule, :func:`robot_input`); a
    robot's neighbours read theirs from here only when that pose is finite, so each reads
    the numbers :func:`ring_errors` would compute for it.
    """
    rot = (math.cos(sh.rotation), math.sin(sh.rotation))
    axis = params.heading_mode == "axis"
    for i in range(lo, hi):
        own_q = (q[i, 0], q[i, 1], q[i, 2])
        inp = _robot_input(COMPILED, q=own_q, wheels=(0.0, 0.0), phi=phi[i], q_prev=own_q,
                           phi_prev=phi[i], prev_fresh=False, q_next=own_q, phi_next=phi[i],
                           next_fresh=False, obstacle=(0.0, 0.0), bad=False)
        s, e = _own_errors(COMPILED, shape=sh, floor=params.scale_floor, rot=rot, axis=axis,
                           q=inp.q, phi=inp.phi)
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
    h, x0, y0, nx, ny, order, keys, rank = grid
    rot = (math.cos(sh.rotation), math.sin(sh.rotation))
    for i in range(lo, hi):
        x, y, th, ph = q[i, 0], q[i, 1], q[i, 2], phi[i]
        if sensing != SENSE_GIVEN:
            if sensing == SENSE_GRID:
                j, best, exact = _grid_closest(i, q, h, x0, y0, nx, ny, order, keys, rank,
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
        p, m = prev[i], nxt[i]
        inp = _robot_input(COMPILED, q=(x, y, th), wheels=(wheels[i, 0], wheels[i, 1]), phi=ph,
                           q_prev=(q[p, 0], q[p, 1], q[p, 2]), phi_prev=phi[p],
                           prev_fresh=valid[i], q_next=(q[m, 0], q[m, 1], q[m, 2]),
                           phi_next=phi[m], next_fresh=valid[i], obstacle=(ob[i, 0], ob[i, 1]),
                           bad=bad_all)
        pv, nv = inp.prev_valid > 0.0, inp.next_valid > 0.0
        r = own[i]
        a = own[p] if pv else r  # a missing neighbour: ring_errors computes the robot's own
        b = own[m] if nv else r
        ring = ((r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7]),
                (r[8], r[9], r[10], r[11], r[12], r[13], r[14]),
                (a[12], a[13], a[14]), (b[12], b[13], b[14]))
        o = _kernel_ring(inp, ring, rot, xp=COMPILED, shape=sh, params=params, robot=robot,
                         rulebase=rb)
        _store(o, fout[i], bout[i])
        wl, wr = o.wl, o.wr
        if not (_finite(wl) and _finite(wr)):  # as the ideal backend's Backend._safe
            wl, wr = 0.0, 0.0
            rejected += 1
        wl = min(max(wl, -wmax), wmax)
        wr = min(max(wr, -wmax), wmax)
        if stopped:
            wl, wr = 0.0, 0.0
        w_out[i, 0], w_out[i, 1] = wl, wr
        x, y, th = q[i, 0], q[i, 1], q[i, 2]  # the true pose moves, sanitised or not
        if advance:
            x, y, th = _arc(COMPILED, x=x, y=y, theta=th, v=0.5 * (wl + wr),
                            omega=(wl - wr) / (2.0 * robot.half_axle), dt=dt)
        q_out[i, 0], q_out[i, 1], q_out[i, 2] = x, y, th
    return sep, rejected, far, near_sum, near_n


class _World(NamedTuple):
    grid: Any
    own: Any
    world: Any


@cache
def _compiled_world() -> _World:
    """Compile (or load from numba's cache) the grid and the two passes of the step."""
    jit.cache_with_step(sys.modules[__name__])  # its cached loops inline the step
    k = jit.compiled_step()  # first: it imports numba as the step is compiled (jit._numba)
    import numba
    mg = dict(globals())
    mg["_kernel_ring"], mg["_own_errors"], mg["_store"] = k.kernel_ring, k.own_errors, k.store
    mg["_robot_input"], mg["_arc"] = k.robot_input, k.arc

    def compiled(name: str, **options: Any) -> Any:
        return numba.njit(cache=True, **options)(
            types.FunctionType(globals()[name].__code__, mg, name))

    mg["_finite"] = compiled("_finite", inline="always")
    for name in ("_grid", "_seek", "_grid_closest"):
        mg[name] = compiled(name, error_model="numpy")
    return _World(mg["_grid"], compiled("_own", error_model="numpy", nogil=True),
                  compiled("_world", error_model="numpy", nogil=True))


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
_NO_GRID = (1.0, 0.0, 0.0, 1, 1, np.empty(0, dtype=np.intp), np.empty(0, dtype=np.int64),
            np.empty(0, dtype=np.int64))


class WorldKernel:
    """One compiled call a step for a team of ``ideal`` robots: sense, control and move.

    Set up once per run with what does not change over it (the ring, the settings); each
    :meth:`step` then runs :func:`_world` over the team, in one slice per core from
    :data:`PARALLEL_MIN` robots. The in-process simulator uses it when the team is all
    ``ideal`` (``world_sim/step_compiled.py``); everything else goes through
    :func:`swarm_agent.core.jit.team_step`.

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
        self._P, self._R = params_record(params), robot_record(robot)
        self._rb = rulebase_tables(rulebase)
        self.sensor_range, self.dt = float(sensor_range), float(dt)
        #: Side of the sensing grid's cells, m (any side gives the same answers): first
        #: :data:`GRID_CELL` (a quarter of the range if that is less), then adapted.
        self.cell = min(GRID_CELL, self.sensor_range / 4.0) if self.sensor_range > 0 else 1.0
        self._entry: Any = None
        self._order: Any = _NO_GRID[5]  # the last grid's order: the next one's hint

    def grid(self, q: Array) -> Any:
        """The cells :meth:`step` senses from (:func:`_grid`), or None.

        None where they cannot be made (no finite position, or a box too large for 64-bit
        cell keys): the caller then senses the team itself and gives the obstacles.
        """
        q = np.ascontiguousarray(q, dtype=float)
        hint = self._order if self._order.shape[0] == q.shape[0] else _NO_GRID[5]
        ok, x0, y0, nx, ny, order, keys, rank = _compiled_world().grid(q, self.cell, hint)
        if not ok:
            return None
        self._order = order
        return (self.cell, x0, y0, nx, ny, order, keys, rank)

    def step(self, q: Array, wheels: Array, shape: ShapeState, *, obstacle: Array | None = None,
             grid: Any = None, advance: bool = True, stopped: bool = False) -> WorldOut:
        """One step from poses ``q`` (n, 3) and measured ``wheels`` (n, 2).

        Each robot's closest robot comes from ``obstacle`` (n, 2), NaN where none, when it
        is given; else from the cells ``grid`` of :meth:`grid`; else over all ``n`` robots.
        ``advance`` false holds the poses (the last sample); ``stopped`` zeroes every
        command applied.
        """
        n = self.n
        q = np.ascontiguousarray(q, dtype=float)
        wheels = np.ascontiguousarray(wheels, dtype=float)
        if obstacle is not None:
            sensing, ob = SENSE_GIVEN, np.array(obstacle, dtype=float)
        else:
            sensing, ob = (SENSE_DENSE if grid is None else SENSE_GRID), np.empty((n, 2))
        bad_all = not shape_finite(shape)
        sh = shape_record(STOP_SHAPE if bad_all else shape)
        # column-major: each output a contiguous column, as the log stores them (one block
        # copy a column per sample, not a strided gather)
        fout = np.empty((FLOAT_COLS, n)).T
        bout = np.empty((FLAG_COLS, n), dtype=np.bool_).T
        q_out, w_out = np.empty((n, 3)), np.empty((n, 2))
        own = np.empty((n, OWN_COLS))
        phi, prev, nxt, valid = self._ring
        head: tuple[Any, ...] = (q, phi, sh, self._P, own)
        tail: tuple[Any, ...] = (
            q, wheels, phi, prev, nxt, valid, ob, sensing, grid or _NO_GRID, self.sensor_range,
            bad_all, sh, self._P, self._R, self._rb, bool(advance), bool(stopped), self.dt,
            own, fout, bout, q_out, w_out)
        k = threads() if n >= PARALLEL_MIN else 1
        if self._entry is None:
            c = _compiled_world()
            self._entry = (_entry_point(c.own, head), _entry_point(c.world, tail))
        own_ep, ep = self._entry
        if k <= 1:
            own_ep(0, n, *head)
            sep, rejected, far, near_sum, near_n = ep(0, n, *tail)
        else:
            cuts = list(itertools.pairwise([n * j // k for j in range(k + 1)]))
            for job in [pool().submit(own_ep, lo, hi, *head) for lo, hi in cuts]:
                job.result()  # every row of own before any robot reads its neighbours'
            parts = [job.result() for job in [pool().submit(ep, lo, hi, *tail)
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

    As in :func:`swarm_agent.core.jit.team_step`: the arguments' types are the same at every step, so numba's
    per-call typing of the records is skipped after the first step (the dispatcher itself
    where no entry point is found).
    """
    fn(0, 0, *tail)
    sig = tuple(fn.typeof_pyval(a) for a in (0, 0, *tail))
    ov = fn.overloads.get(sig)
    return ov.entry_point if ov is not None else fn
