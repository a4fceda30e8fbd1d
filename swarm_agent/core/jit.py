"""Optional compiled back-end: the step's one text (:mod:`.kernel`) through numba.

numba is an optional dependency (``pip install 'nsb-swarm[jit]'``). When it is importable
and :func:`enabled` says so, the in-process simulator runs a team as a compiled loop of the
one-robot step instead of numpy columns. The text compiled is that of :mod:`.kernel`,
:mod:`.kernel_tasks` and :mod:`.kernel_task1` itself: each of their functions is compiled
with the others' compiled versions as its globals, and the back-end ``xp`` is
:data:`COMPILED`, a numba type whose methods (``xp.where``, ``xp.maximum``, ``xp.fuzzy`` ...)
are compiled float helpers, resolved when the step is compiled. Two more substitutions:

* the parameters (frozen dataclasses) are passed as namedtuples of their scalar fields;
* the rule base is passed as its paired tables (:class:`.fuzzy.PairTables`), evaluated by
  :func:`.fuzzy.pair_gains` compiled, the 64 x 36 product as a loop (:func:`_rule_sums`;
  so results agree with the Python step to rounding).

Two entry points run it over a team: :func:`team_step` here (the controller's
``control_step``), and :class:`world_sim.jit_world.WorldKernel`, the whole world step of an
all-``ideal`` team in one call; both use the functions :func:`compiled_step` compiles.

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
import hashlib
import importlib.util
import itertools
import math
import os
import sys
import types
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from . import fuzzy, kernel, kernel_tasks, kinematics, records, sanitize, xp_float
from .fuzzy import RuleBase
from .params import ControllerParams, RobotParams
from .records import FLAG_COLS, FLOAT_COLS, ControlInput
from .shapes import ShapeState

__all__ = ["COMPILED", "FLAG_COLS", "FLOAT_COLS", "PARALLEL_MIN", "Compiled", "available",
           "cache_with_step", "compiled_step", "enabled", "params_record", "pool", "refresh_cache",
           "robot_record", "rulebase_tables",
           "shape_record", "supports", "team_step", "threads"]

Array = NDArray[np.float64]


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


def _rule_sums(m: Any, de: Any, pair: Array, il: int, ir: int) -> Any:
    """:func:`.xp_float.rule_sums` as loops: each system's 32 rules into its 18 columns.

    The paired table is block diagonal (rows 0-31 feed columns 0-17, rows 32-63 columns
    18-35), so each rule is added to its own block only; the other block's products are
    exact zeros. The same products and sums in the same order as the float host's product.
    """
    M = pair[il, ir]
    return _fuzzy_block(m, 0, de, M, 0, 0) + _fuzzy_block(m, 6, de, M, 32, 18)


def _team(q: Array, wheels: Array, phi: Array, qp: Array, php: Array, pv: Any, qn: Array,
          phn: Array, nv: Any, ob: Array, bad: bool, sh: Any, params: Any, robot: Any, rb: Any,
          fout: Array, bout: Any) -> None:
    """The one-robot step over a team (compiled): the input rule, the kernel, the packing."""
    for i in range(q.shape[0]):
        inp = _robot_input(COMPILED, q=(q[i, 0], q[i, 1], q[i, 2]),
                           wheels=(wheels[i, 0], wheels[i, 1]), phi=phi[i],
                           q_prev=(qp[i, 0], qp[i, 1], qp[i, 2]), phi_prev=php[i],
                           prev_fresh=pv[i], q_next=(qn[i, 0], qn[i, 1], qn[i, 2]),
                           phi_next=phn[i], next_fresh=nv[i], obstacle=(ob[i, 0], ob[i, 1]),
                           bad=bad)
        _store(_kernel(inp, xp=COMPILED, shape=sh, params=params, robot=robot, rulebase=rb),
               fout[i], bout[i])


# the compiled functions the team loop calls, set by compiled_step()
_kernel: Any = None
_robot_input: Any = None
_store: Any = None
#: Teams at least this large are split into one slice per core, each slice run by the
#: compiled loop in its own thread (the loop releases the GIL). Smaller teams run serially.
PARALLEL_MIN = 1000
_pair_gains: Any = None  # fuzzy.pair_gains compiled, set by compiled_step()


class Compiled(NamedTuple):
    """The compiled functions :func:`compiled_step` returns."""

    team: Any  # the team loop of :func:`team_step`
    kernel_ring: Any  # :func:`.kernel.kernel_ring` and :func:`.kernel_tasks.own_errors`, for
    own_errors: Any  # the world step of :mod:`world_sim.jit_world`
    store: Any  # :func:`.records.store`
    robot_input: Any  # :func:`.sanitize.robot_input`
    arc: Any  # :func:`.kinematics.arc`


class _Compiled:
    """The compiled back-end ``xp``: numba types it as :class:`_XpType` (see :func:`_backend`)."""


#: The back-end the compiled step runs on: ``xp.where(c, a, b)`` ... resolve at compile time.
COMPILED = _Compiled()


def _truth(c: Any) -> bool:
    return bool(c)


def _fuzzy(rb: Any, e2: Any, e3: Any, vl: float, vr: float) -> Any:
    return _pair_gains(COMPILED, rb, e2, e3, vl, vr)


#: ``xp.<name>`` of :data:`COMPILED`: the float host's own function (:mod:`.xp_float`; math's
#: for ``cos``, ``atan2`` ...) where numba compiles it, else the compiled one's float function.
_METHODS: dict[str, Any] = {
    **{name: getattr(xp_float, name) for name in xp_float.__all__},
    "any": _truth, "all": _truth, "rule_sums": _rule_sums, "fuzzy": _fuzzy}


def _backend(numba: Any) -> None:
    """Register :data:`COMPILED`'s numba type and its methods (once, at the first compile)."""
    from numba.core import types as nt
    from numba.core.imputils import lower_constant
    from numba.extending import NativeValue, models, overload_method, register_model, typeof_impl, unbox

    class _XpType(nt.Type):
        def __init__(self) -> None:
            super().__init__(name="SwarmCompiledXp")

    xp_type = _XpType()
    typeof_impl.register(_Compiled)(lambda val, c: xp_type)
    register_model(_XpType)(models.OpaqueModel)
    unbox(_XpType)(lambda typ, obj, c: NativeValue(c.context.get_dummy_value()))
    lower_constant(_XpType)(lambda context, builder, ty, pyval: context.get_dummy_value())
    for name, fn in _METHODS.items():
        _method(numba, overload_method, _XpType, name, fn)


def _method(numba: Any, overload_method: Any, cls: Any, name: str, fn: Any) -> None:
    """``xp.name(*args)`` on :data:`COMPILED`: the compiled ``fn(*args)`` (math's as they are)."""
    if isinstance(fn, types.BuiltinFunctionType):  # math.cos ...: numba has its own
        c, argc = fn, 2 if fn in (math.atan2, math.copysign) else 1
    else:
        c, argc = numba.njit(cache=True, error_model="numpy")(fn), fn.__code__.co_argcount
    impls = {1: lambda self, a: lambda self, a: c(a),
             2: lambda self, a, b: lambda self, a, b: c(a, b),
             3: lambda self, a, b, d: lambda self, a, b, d: c(a, b, d),
             5: lambda self, a, b, d, e, f: lambda self, a, b, d, e, f: c(a, b, d, e, f)}
    overload_method(cls, name, inline="always")(impls[argc])


#: Functions of the step compiled as functions of their own (small leaves, which LLVM
#: inlines where it pays); every other one is inlined into the kernel at numba's IR level
#: (the fastest split measured: docs/architecture.md).
_OWN_FUNCTIONS = ("kernel", "kernel_ring", "wrap", "smoothstep", "slot", "robot_input", "arc",
                  "pair_gains", "clip_input", "wheel_grades", "error_grades")
#: Where the text starts: the step, and the input rule, the arc and the TS evaluator the
#: compiled loops call. Every module of the core whose functions these reference is compiled
#: too (:func:`_text_modules`): a new piece of the step in a module of its own needs no edit here.
_ROOTS = (kernel, sanitize, kinematics, fuzzy)


#: Modules outside the core whose cached compiled loops call the step (they register here
#: before their first compile: :func:`refresh_cache` clears their cache with the step's).
_CALLERS: list[Any] = []


def cache_with_step(module: Any) -> None:
    """Have ``module``'s cached compiled loops dropped whenever the step's are (:func:`refresh_cache`)."""
    if module not in _CALLERS:
        _CALLERS.append(module)


def _text_modules() -> list[Any]:
    """The modules of the step's text: :data:`_ROOTS` and the core modules they call into."""
    seen: list[Any] = []
    todo = list(_ROOTS)
    while todo:
        mod = todo.pop(0)
        if mod in seen:
            continue
        seen.append(mod)
        todo += [sys.modules[v.__module__] for v in vars(mod).values()
                 if isinstance(v, types.FunctionType) and v.__module__ != __name__
                 and v.__module__.startswith(f"{__package__}.")]
    return seen


def _rebind(fn: Any, g: dict[str, Any]) -> Any:
    """``fn`` with the globals ``g``, its keyword-only parameters made plain ones.

    numba types no keyword-only parameter (it folds a call's keywords onto positions), so
    the compiled copy takes them as ordinary parameters, in their order; the calls of the
    text, by keyword, read the same.
    """
    code = fn.__code__
    kw = code.co_kwonlyargcount
    code = code.replace(co_argcount=code.co_argcount + kw, co_kwonlyargcount=0)
    names = code.co_varnames[code.co_argcount - kw:code.co_argcount]
    kwd = fn.__kwdefaults__ or {}
    tail = tuple(kwd[n] for n in names[len(names) - len(kwd):]) if kwd else ()
    if kwd and set(kwd) != set(names[len(names) - len(kwd):]):
        raise TypeError(f"{fn.__name__}: keyword-only defaults must be the last parameters")
    return types.FunctionType(code, g, fn.__name__, (fn.__defaults__ or ()) + tail or None)


def refresh_cache(*callers: Any) -> None:
    """Drop numba's cached code of the step where the step's text changed since it was cached.

    numba keys a cached function on its own file, not on the functions it calls or inlines:
    after an edit of ``deadlock.py`` alone, ``kernel.kernel_ring`` and every loop above it
    loaded their old machine code from the cache, and the compiled team silently ran the old
    law. The step's modules, this one and ``callers`` (modules whose cached loops call the
    step, such as the world's compiled step) share one digest of their sources; where a
    module's cache folder (numba's choice: ``NUMBA_CACHE_DIR``, ``__pycache__`` or the user's
    cache) holds another stamp, its ``.nbi``/``.nbc`` files go, and numba compiles anew.
    """
    from numba.core.caching import FunctionCache  # numba's own choice of a module's folder

    mods = [*_text_modules(), sys.modules[__name__], *callers]
    digest = hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in mods)).hexdigest()
    for m in mods:
        fn = next(v for v in vars(m).values()
                  if isinstance(v, types.FunctionType) and v.__module__ == m.__name__)
        try:
            folder = Path(FunctionCache(fn).cache_path)
            base = m.__name__.rsplit(".", 1)[-1]
            stamp = folder / f"{base}.step-text"
            if stamp.is_file() and stamp.read_text() == digest:
                continue
            for f in [*folder.glob(f"{base}.*.nbi"), *folder.glob(f"{base}.*.nbc")]:
                f.unlink()
            stamp.write_text(digest)
        except (OSError, RuntimeError):  # no folder numba could cache in: nothing is cached
            continue


def _numba() -> Any:
    """numba, imported with its SLP vectoriser on unless ``NUMBA_SLP_VECTORIZE`` says otherwise.

    numba turns LLVM's SLP (straight-line) vectoriser off by default (numba#8705); the
    step's values are tuples, which only it vectorises: with it the 18 sums of
    :func:`_add_rule` run as vector multiplies and adds, each in its own order (no
    reassociation). The setting is per process, read when numba builds its first compiler:
    a process that compiled other numba code first keeps its own (the same results, not
    the same speed).
    """
    if "NUMBA_SLP_VECTORIZE" not in os.environ:
        os.environ["NUMBA_SLP_VECTORIZE"] = "1"  # read when numba is first imported ...
        if "numba" in sys.modules:  # ... or here, if something imported it first
            sys.modules["numba"].core.config.SLP_VECTORIZE = 1
    import numba

    _registries_without_scipy()
    return numba


def _registries_without_scipy() -> None:
    """Import numba's numpy implementations without importing scipy.linalg.

    ``numba.np.arraymath`` imports ``scipy.linalg`` (when installed) at numba's first
    compile or cache load, for one flag: whether ``np.correlate`` and ``np.convolve`` may
    call BLAS (docs/benchmarks.md: most of a ``--jit`` run's cache load). The step calls
    neither; with the module hidden while numba looks, the flag is false, and scipy is
    imported later by whoever needs it.
    """
    name = "scipy.linalg.cython_blas"
    if "numba.np.arraymath" in sys.modules or name in sys.modules:
        return
    sys.modules[name] = None  # type: ignore[assignment]  # import raises ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if sys.modules.get(name, 0) is None:
            del sys.modules[name]


@cache
def compiled_step() -> Compiled:
    """Compile (or load from numba's cache) the step and the team loop; the first call takes seconds."""
    global _kernel, _add_rule, _fuzzy_block, _pair_gains
    numba = _numba()

    refresh_cache(*_CALLERS)

    def jit(fn: Any, g: dict[str, Any], inline: Literal["never", "always"] = "never") -> Any:
        return numba.njit(cache=True, error_model="numpy", inline=inline)(_rebind(fn, g))

    # every function of the text compiled (lazily: only what the loops reach is compiled),
    # each with its module's globals in which the text's functions are their compiled copies
    compiled: dict[Any, Any] = {}
    spaces = []
    for mod in _text_modules():
        g = dict(vars(mod))
        spaces.append(g)
        for name, fn in vars(mod).items():
            if isinstance(fn, types.FunctionType) and fn.__module__ == mod.__name__:
                compiled[fn] = jit(fn, g, "never" if name in _OWN_FUNCTIONS else "always")
    for g in spaces:
        g.update({name: compiled[v] for name, v in g.items()
                  if isinstance(v, types.FunctionType) and v in compiled})
    _pair_gains = compiled[fuzzy.pair_gains]
    _add_rule = numba.njit(cache=True, inline="always")(_add_rule)
    _fuzzy_block = numba.njit(cache=True, inline="always")(_fuzzy_block)
    _backend(numba)
    _kernel = compiled[kernel.kernel]
    mg = dict(globals())
    mg["_kernel"] = _kernel
    mg["_robot_input"] = compiled[sanitize.robot_input]
    mg["_store"] = numba.njit(cache=True)(records.store)
    team = numba.njit(cache=True, error_model="numpy", nogil=True)(
        types.FunctionType(_team.__code__, mg, "_team"))
    return Compiled(team, compiled[kernel.kernel_ring], compiled[kernel_tasks.own_errors],
                    mg["_store"], compiled[sanitize.robot_input], compiled[kinematics.arc])


def threads() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@cache
def pool() -> ThreadPoolExecutor:
    """The threads the compiled loops of a large team run on (one per core)."""
    return ThreadPoolExecutor(max_workers=threads(), thread_name_prefix="swarm-jit")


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
def params_record(params: ControllerParams) -> Any:
    """``params`` as the namedtuple the compiled step takes."""
    return _as_record(params, _ParamsRecord)


@cache
def robot_record(robot: RobotParams) -> Any:
    """``robot`` as the namedtuple the compiled step takes."""
    return _as_record(robot, _RobotRecord)


_NO_RULES = (np.zeros((3, 3, 64, 36)), np.array([-1.0, -1 / 3, 1 / 3, 1.0]), 1.0, 2 / 3,
             np.ones(6), np.tile([-1.0, 1.0], (6, 1)), np.full(6, 2.0))


#: Tables of the rule bases seen, by id (a RuleBase holds a dict, so it is not hashable).
_TABLES: dict[int, tuple[RuleBase, Any]] = {}


def rulebase_tables(rb: RuleBase | None) -> Any:
    """The rule base as the arrays :func:`.fuzzy.pair_gains` reads (a placeholder for None)."""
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


def shape_record(s: ShapeState) -> ShapeState:
    """The shape with the field types the compiled kernel was compiled for."""
    return ShapeState(float(s.t), float(s.a), float(s.b), float(s.m), float(s.star_offset),
                      int(s.star_lobes), (float(s.center[0]), float(s.center[1])),
                      float(s.rotation), float(s.a_dot), float(s.b_dot), float(s.m_dot),
                      float(s.star_offset_dot), (float(s.center_dot[0]), float(s.center_dot[1])),
                      float(s.rotation_rate))


def team_step(inp: ControlInput, bad: bool, shape: ShapeState, params: ControllerParams,
              robot: RobotParams, rulebase: RuleBase | None) -> tuple[Array, Any]:
    """The compiled step on a team's inputs; ``(floats (n, 21), flags (n, 4))``.

    ``bad``: every robot stops, flagged invalid (the shape was not finite).
    """
    if params.gains == "fuzzy" and rulebase is None:
        raise ValueError("gains='fuzzy' needs a rulebase")
    n = np.shape(inp.q)[0]
    fout = np.empty((n, FLOAT_COLS))
    bout = np.empty((n, FLAG_COLS), dtype=np.bool_)
    arrays = tuple(np.ascontiguousarray(a, dtype=np.bool_ if k in ("prev_valid", "next_valid")
                                        else float) for k, a in zip(inp._fields, inp, strict=True))
    P, R = params_record(params), robot_record(robot)
    key = (type(P), tuple(map(type, P)), tuple(map(type, R)), tuple(a.ndim for a in arrays),
           all(a.flags.writeable for a in arrays))
    rest = (bool(bad), shape_record(shape), P, R, rulebase_tables(rulebase))
    k = threads() if n >= PARALLEL_MIN else 1
    if k <= 1:
        _call((*arrays, *rest, fout, bout), key)
        return fout, bout
    _call((*(a[:1] for a in arrays), *rest, fout[:1], bout[:1]), key)  # compiled before the threads
    cuts = [n * j // k for j in range(k + 1)]
    jobs = [pool().submit(_call, (*(a[lo:hi] for a in arrays), *rest, fout[lo:hi], bout[lo:hi]),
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
    fn = compiled_step().team
    fn(*args)  # compiles, or loads numba's cache, for these types
    if key[-1]:  # writeable arrays only (a read-only array has a numba type of its own)
        sig = tuple(fn.typeof_pyval(a) for a in args)
        ov = fn.overloads.get(sig)
        if ov is not None:
            _ENTRY[key] = ov.entry_point
