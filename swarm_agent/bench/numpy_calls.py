"""Every numpy call of the team's control step, counted and timed by function and kind.

At the paper's 21 robots a numpy call costs its dispatch, not its arithmetic, so the numpy
team step is as fast as the number and the kind of its calls. This probe counts them: the
kernel's numpy modules (the back-end :mod:`.xp_numpy`, :mod:`.sanitize`, :mod:`.records`,
:mod:`.fuzzy`) see a ``numpy`` whose array constructors and ``where`` are wrapped, and the
step's inputs are views of an ndarray subclass whose ``__array_ufunc__`` and
``__array_function__`` record each call (the calling function of the step, the ufunc, and
whether it met equal shapes, a Python scalar or a broadcast) and its time. Everything the
step computes flows from those inputs or those constructors, so every call is seen once.

The wrappers add their own cost, so the times are inflated (about 2x on this machine) and
only their proportions mean much; the counts are exact. The outputs are those of the
unwrapped step, which :func:`count` checks::

    python -m swarm_agent.bench.numpy_calls --scenario S2 --robots 21 --duration 20
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["count", "main"]

_CONSTRUCTORS = ("array", "empty", "zeros", "ones", "full", "concatenate", "stack", "empty_like")
_clock = time.perf_counter


class _Probe:
    """The counters of one run."""

    def __init__(self) -> None:
        self.by_function: collections.Counter[str] = collections.Counter()
        self.by_kind: collections.Counter[str] = collections.Counter()
        self.seconds: collections.defaultdict[str, float] = collections.defaultdict(float)

    def book(self, kind: str, seconds: float) -> None:
        frame = sys._getframe(2)
        while frame.f_back is not None and (frame.f_code.co_filename == __file__
                                            or "/numpy/" in frame.f_code.co_filename):
            frame = frame.f_back
        self.by_function[f"{Path(frame.f_code.co_filename).stem}.{frame.f_code.co_name}"] += 1
        self.by_kind[kind] += 1
        self.seconds[kind] += seconds


_PROBE: _Probe | None = None


def _plain(x: Any) -> Any:
    if isinstance(x, _Counted):
        return x.view(np.ndarray)
    if isinstance(x, (list, tuple)):
        return type(x)(_plain(v) for v in x)
    return x


def _counted(x: Any) -> Any:
    if type(x) is np.ndarray:
        return x.view(_Counted)
    if isinstance(x, tuple):
        return tuple(_counted(v) for v in x)
    return x


def _booked(label: str, fn: Any, args: Any, kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` on plain arrays, booked under ``np.<label>``; a counted result."""
    a, kw = _plain(list(args)), {k: _plain(v) for k, v in kwargs.items()}
    t = _clock()
    out = fn(*a, **kw)
    if _PROBE is not None:
        _PROBE.book(f"np.{label}", _clock() - t)
    return _counted(out)


def _shape(x: Any) -> tuple[int, ...]:
    return x.shape if isinstance(x, np.ndarray) else ()


class _Counted(np.ndarray):
    """An ndarray whose every ufunc and numpy-function call is booked in :data:`_PROBE`."""

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        args = [_plain(v) for v in inputs]
        if "out" in kwargs:
            kwargs["out"] = tuple(_plain(v) for v in kwargs["out"])
        shapes = {_shape(v) for v in args}
        if any(isinstance(v, (float, int)) for v in args):
            how = "python scalar"
        else:
            how = "broadcast" if len(shapes) > 1 else "equal shapes"
        name = ufunc.__name__ if method == "__call__" else f"{ufunc.__name__}.{method}"
        t = _clock()
        out = getattr(ufunc, method)(*args, **kwargs)
        if _PROBE is not None:
            _PROBE.book(f"{name} ({how})", _clock() - t)
        return _counted(out)

    def __array_function__(self, func: Any, types_: Any, args: Any, kwargs: Any) -> Any:
        return _booked(func.__name__, func, args, kwargs)


def _numpy_proxy() -> types.ModuleType:
    """``numpy`` with its array constructors and ``where`` returning counted arrays."""
    proxy = types.ModuleType("numpy")

    def wrapped(name: str) -> Any:
        fn = getattr(np, name)

        def call(*args: Any, **kwargs: Any) -> Any:
            return _booked(name, fn, args, kwargs)

        return call

    for name in dir(np):
        if not name.startswith("__"):
            setattr(proxy, name, getattr(np, name))
    for name in (*_CONSTRUCTORS, "where"):
        setattr(proxy, name, wrapped(name))
    return proxy


def count(*, scenario: str = "S2", robots: int = 21, duration: float = 20.0) -> dict[str, Any]:
    """Run ``scenario`` in process on the numpy team and book every numpy call of its steps.

    Returns
    -------
    dict
        ``steps``, ``calls_per_step``, ``by_function`` and ``by_kind`` (calls a step),
        ``us_by_kind`` (wrapped microseconds a step), and ``same_outputs`` (the log of the
        probed run equals an unprobed run's, field for field).
    """
    global _PROBE
    import os

    from swarm_agent.core import (
        ControllerParams,
        RobotParams,
        controller,
        fuzzy,
        get_scenario,
        records,
        sanitize,
        xp_numpy,
    )
    from swarm_agent.core.records import KernelIn
    from swarm_agent.rulebase_io import load_rulebase
    from world_sim.engine import simulate

    os.environ["SWARM_JIT"] = "0"
    params, robot, rulebase = ControllerParams(), RobotParams(), load_rulebase()

    def run() -> Any:
        return simulate(get_scenario(scenario), robots=robots, duration=duration, dt=0.05, seed=0,
                        params=params, robot=robot, rulebase=rulebase)

    plain = run()
    # xp_numpy binds numpy at its top; sanitize, records, fuzzy (and the rest of the core)
    # import it in the function that uses it (no numpy in an agent), so they see the proxy
    # through ``sys.modules`` while the probed run lasts.
    modules = (xp_numpy,)
    saved_np = [m.np for m in modules]
    _ = (sanitize, records, fuzzy)
    saved_where, saved_kernel = xp_numpy.where, controller.kernel
    proxy = _numpy_proxy()

    def kernel(inp: Any, **kw: Any) -> Any:
        return saved_kernel(KernelIn(*(_counted(v) for v in inp)), **kw)

    probe = _PROBE = _Probe()
    try:  # the patches are undone whatever happens
        for m in modules:
            vars(m)["np"] = proxy
        sys.modules["numpy"] = proxy
        vars(xp_numpy)["where"] = proxy.where
        vars(controller)["kernel"] = kernel
        probed = run()
    finally:
        sys.modules["numpy"] = np
        for m, saved in zip(modules, saved_np, strict=True):
            vars(m)["np"] = saved
        vars(xp_numpy)["where"] = saved_where
        vars(controller)["kernel"] = saved_kernel
        _PROBE = None
    steps = round(duration / 0.05) + 1
    fields = ("q", "q_d", "wheels", "sigma2_err", "sigma3_err", "lam2", "lam3", "contrib")
    same = all(np.asarray(getattr(plain, f)).tobytes() == np.asarray(getattr(probed, f)).tobytes()
               for f in fields)
    return {"scenario": scenario, "robots": robots, "steps": steps,
            "calls_per_step": sum(probe.by_kind.values()) / steps,
            "by_function": {k: v / steps for k, v in probe.by_function.most_common()},
            "by_kind": {k: v / steps for k, v in probe.by_kind.most_common()},
            "us_by_kind": {k: 1e6 * probe.seconds[k] / steps for k in probe.by_kind},
            "same_outputs": same}


def main(argv: list[str] | None = None) -> int:
    """Command line: count, print the two tables, optionally write the report as JSON."""
    ap = argparse.ArgumentParser(prog="python -m swarm_agent.bench.numpy_calls",
                                 description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--scenario", default="S2")
    ap.add_argument("--robots", type=int, default=21)
    ap.add_argument("--duration", type=float, default=20.0, help="length of the run, s")
    ap.add_argument("--top", type=int, default=25, help="rows of each table")
    ap.add_argument("--json", type=Path, help="also write the report here")
    a = ap.parse_args(argv)
    if a.robots < 2 or not a.duration > 0.0:
        ap.error("--robots must be at least 2 and --duration positive")
    rep = count(scenario=a.scenario, robots=a.robots, duration=a.duration)
    print(f"{rep['scenario']}, {rep['robots']} robots, {rep['steps']} steps: "
          f"{rep['calls_per_step']:.0f} numpy calls a step; outputs "
          f"{'equal to' if rep['same_outputs'] else 'DIFFERENT from'} an unprobed run")
    print("\ncalls a step, by function of the step:")
    for k, v in list(rep["by_function"].items())[:a.top]:
        print(f"  {v:7.1f}  {k}")
    print("\ncalls a step and wrapped us a step, by kind:")
    for k, v in list(rep["by_kind"].items())[:a.top]:
        print(f"  {v:7.1f}  {rep['us_by_kind'][k]:8.1f} us  {k}")
    if a.json is not None:
        a.json.write_text(json.dumps(rep, indent=2) + "\n")
    return 0 if rep["same_outputs"] else 1


if __name__ == "__main__":
    sys.exit(main())
