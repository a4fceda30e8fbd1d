"""Sweep specifications: a grid of in-process runs read from a TOML or YAML file.

A spec crosses scenarios x starts x backends x team sizes x controllers x parameter sets x
impairment sets x seeds (starts, backends and impairments default to the preset's and none).
Every combination is one *cell*, identified by a hash of its resolved settings, so that a
sweep re-run with the same spec skips the cells it already finished (resume), and a cell
whose settings changed (an edited parameter, another duration) is run again. Example::

    scenarios = ["S1"]
    seeds = {start = 0, count = 100}   # or a count (100), or a list ([0, 5, 7])
    robots = [21]                      # team sizes; default: each preset's own
    duration = 120.0                   # s; default: each preset's own
    dt = 0.05
    controllers = ["default"]          # controller presets (docs/sweeps.md)
    jit = false                        # compiled team kernel on the workers

    [params.default]                   # one named set of ControllerParams overrides
    [params.no_escape]
    detour_clearance = 0.0
    barrier_rate = 0.0

    starts = ["preset", "random"]      # the preset's start, or S1's random positions
    backends = ["", "pioneer"]         # --backend specs for every robot; "": the preset's
    spacing = "auto"                   # other team sizes: grow the shape as swarm sim does
    [impairments.none]                 # named sets of world_sim.impair.Impairments
    [impairments.loss_10]
    loss = 0.1

The spec is checked whole before anything runs: unknown keys, scenarios, controllers or
parameter names, and values out of range are errors that name the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm_agent.core import SCENARIOS, ControllerParams, get_scenario
from swarm_agent.core.params import CONTROLLERS, controller_preset

__all__ = ["CONTROLLERS", "STARTS", "Cell", "SweepSpec", "load_spec", "parse_spec"]

# Controller presets a spec may name (``controllers``): CONTROLLERS of core.params,
# ``default`` (the project's controller) and ``paper`` (the paper's method as written,
# docs/interpretation.md); a cell's ``params`` apply on top of its preset.

_TOP_KEYS = {"scenarios", "seeds", "robots", "duration", "dt", "controllers", "params", "jit",
             "name", "starts", "backends", "impairments", "spacing"}

#: Values of the ``starts`` axis: the preset's own start, S1's random positions in the
#: preset's square (``start = "random"``), or on the slots with seeded random headings.
STARTS = ("preset", "random", "random_heading")
SPACINGS = ("paper", "auto")
_MAX_CELLS = 100_000


@dataclass(frozen=True)
class Cell:
    """One run of a sweep: every setting, resolved.

    Attributes
    ----------
    scenario : str
        Preset name.
    robots : int
        Team size.
    seed : int
        Seed of the random start.
    duration, dt : float
        Run length and control period, s.
    controller : str
        Controller preset name.
    variant : str
        Name of the parameter set (a label; not part of the hash).
    params : dict
        The parameter set's overrides of ControllerParams (JSON-ready).
    jit : bool
        Compiled team kernel.
    start : str
        One of :data:`STARTS`.
    backend : str
        ``--backend`` spec for every robot (``""``: the preset's assignment).
    impair_variant : str
        Name of the impairment set (a label; not part of the hash).
    impair : dict
        The set's :class:`~world_sim.impair.Impairments` fields (JSON-ready; empty: none).
    spacing : str
        ``"paper"`` (the preset's shape at any team size) or ``"auto"`` (grown to keep the
        preset's slot spacing, as ``swarm sim --spacing auto``).
    """

    scenario: str
    robots: int
    seed: int
    duration: float
    dt: float
    controller: str
    variant: str
    params: dict[str, Any]
    jit: bool = False
    start: str = "preset"
    backend: str = ""
    impair_variant: str = "none"
    impair: dict[str, Any] = dataclasses.field(default_factory=dict)
    spacing: str = "paper"

    def controller_params(self) -> ControllerParams:
        """The resolved controller settings of this cell."""
        return _resolve(self.controller, self.params)

    @property
    def key(self) -> str:
        """Hash of the settings that determine the result (16 hex digits)."""
        settings = {"scenario": self.scenario, "robots": self.robots, "seed": self.seed,
                    "duration": self.duration, "dt": self.dt, "jit": self.jit,
                    "controller": dataclasses.asdict(self.controller_params())}
        # Only settings off their defaults enter the hash: the keys of older sweeps stay.
        for name, default in (("start", "preset"), ("backend", ""), ("spacing", "paper")):
            if getattr(self, name) != default:
                settings[name] = getattr(self, name)
        if self.impair:
            settings["impair"] = self.impair
        text = json.dumps(settings, sort_keys=True, allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings (what a worker receives)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Cell:
        """Inverse of :meth:`to_dict`."""
        return cls(**data)


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep: the axes and the cells they span (in spec order)."""

    name: str
    cells: tuple[Cell, ...]
    axes: dict[str, list[Any]]


def _controller_names() -> tuple[str, ...]:
    return tuple(CONTROLLERS)


def _resolve(controller: str, params: dict[str, Any]) -> ControllerParams:
    return controller_preset(controller, **params)


def _fail(msg: str) -> ValueError:
    return ValueError(msg)


def _seeds(raw: Any) -> list[int]:
    if isinstance(raw, bool):
        raise _fail("seeds: expected a count, a list of integers or {start, count}")
    if isinstance(raw, int):
        if not 1 <= raw <= _MAX_CELLS:
            raise _fail(f"seeds: a count must be in [1, {_MAX_CELLS}], got {raw}")
        return list(range(raw))
    if isinstance(raw, dict):
        extra = set(raw) - {"start", "count"}
        if extra or "count" not in raw:
            raise _fail("seeds: a table needs 'count' and may have 'start', nothing else")
        start, count = raw.get("start", 0), raw["count"]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in (start, count)):
            raise _fail("seeds: start and count must be integers")
        if start < 0 or not 1 <= count <= _MAX_CELLS:
            raise _fail(f"seeds: need start >= 0 and 1 <= count <= {_MAX_CELLS}")
        return list(range(start, start + count))
    if isinstance(raw, list) and raw and all(isinstance(v, int) and not isinstance(v, bool)
                                             and v >= 0 for v in raw):
        if len(set(raw)) != len(raw):
            raise _fail("seeds: the list repeats a seed")
        return list(raw)
    raise _fail("seeds: expected a count, a non-empty list of integers >= 0 or {start, count}")


def _str_list(raw: Any, key: str) -> list[str]:
    if isinstance(raw, str):
        raw = [raw]
    if not (isinstance(raw, list) and raw and all(isinstance(v, str) for v in raw)):
        raise _fail(f"{key}: expected a non-empty list of names")
    return list(raw)


def _param_set(name: str, raw: Any) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise _fail(f"params.{name}: expected a table of ControllerParams fields")
    fields = {f.name: getattr(ControllerParams(), f.name) for f in dataclasses.fields(ControllerParams)}
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in fields or key == "controller":
            raise _fail(f"params.{name}: unknown controller setting {key!r}; known: "
                        f"{', '.join(sorted(k for k in fields if k != 'controller'))}")
        default = fields[key]
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise _fail(f"params.{name}.{key}: expected true or false, got {value!r}")
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise _fail(f"params.{name}.{key}: expected a string, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(f"params.{name}.{key}: expected a number, got {value!r}")
        else:
            value = float(value)
        out[key] = value
    try:
        ControllerParams(**out)
    except (ValueError, TypeError) as exc:
        raise _fail(f"params.{name}: {exc}") from None
    return out


def _backends(raw: Any) -> list[str]:
    from world_sim.backends import parse_backends

    if isinstance(raw, str):
        raw = [raw]
    if not (isinstance(raw, list) and raw and all(isinstance(v, str) for v in raw)):
        raise _fail("backends: expected a non-empty list of --backend specs (\"\": the preset's)")
    if len(set(raw)) != len(raw):
        raise _fail("backends: the list repeats a spec")
    for b in raw:
        if b:
            try:
                parse_backends([b], 1000)
            except ValueError as exc:
                raise _fail(f"backends: {exc}") from None
    return list(raw)


def _impair_set(name: str, raw: Any, dt: float) -> dict[str, Any]:
    from world_sim.impair import Impairments

    if not isinstance(raw, dict):
        raise _fail(f"impairments.{name}: expected a table of impairments (e.g. loss = 0.1)")
    for key, value in raw.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _fail(f"impairments.{name}.{key}: expected a number, got {value!r}")
    try:
        imp = Impairments.from_dict({k: float(v) for k, v in raw.items()})
        imp.steps(dt)
    except ValueError as exc:
        raise _fail(f"impairments.{name}: {exc}") from None
    return imp.to_dict()


def parse_spec(data: dict[str, Any], *, name: str = "sweep") -> SweepSpec:
    """Check a spec (the parsed TOML/YAML mapping) and expand its cells.

    Raises
    ------
    ValueError
        With a message naming the offending key.
    """
    if not isinstance(data, dict):
        raise _fail("a sweep spec must be a table (mapping) of keys")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise _fail(f"unknown key(s) {unknown}; known: {', '.join(sorted(_TOP_KEYS))}")
    if "scenarios" not in data or "seeds" not in data:
        raise _fail("a sweep spec needs 'scenarios' and 'seeds'")
    scenarios = _str_list(data["scenarios"], "scenarios")
    for s in scenarios:
        if s not in SCENARIOS:
            raise _fail(f"scenarios: unknown scenario {s!r}; choose from {', '.join(SCENARIOS)}")
    seeds = _seeds(data["seeds"])
    robots_raw = data.get("robots", [])
    if isinstance(robots_raw, int) and not isinstance(robots_raw, bool):
        robots_raw = [robots_raw]
    if not (isinstance(robots_raw, list) and all(isinstance(r, int) and not isinstance(r, bool)
                                                 and 1 <= r <= 1_000_000 for r in robots_raw)):
        raise _fail("robots: expected a list of team sizes in [1, 1000000]")
    numbers: dict[str, float | None] = {}
    for key, default in (("duration", None), ("dt", 0.05)):
        v = data.get(key, default)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                              or not math.isfinite(v) or v <= 0.0):
            raise _fail(f"{key}: expected a positive number of seconds, got {v!r}")
        numbers[key] = None if v is None else float(v)
    dt = float(numbers["dt"] or 0.05)
    controllers = _str_list(data.get("controllers", ["default"]), "controllers")
    known = _controller_names()
    for c in controllers:
        if c not in known:
            raise _fail(f"controllers: {c!r} is not a controller of this build; known: "
                        f"{', '.join(known)}")
    raw_params = data.get("params", {"default": {}})
    if not (isinstance(raw_params, dict) and raw_params):
        raise _fail("params: expected a table of named parameter sets")
    params = {str(k): _param_set(str(k), v) for k, v in raw_params.items()}
    jit = data.get("jit", False)
    if not isinstance(jit, bool):
        raise _fail(f"jit: expected true or false, got {jit!r}")
    starts = _str_list(data.get("starts", ["preset"]), "starts")
    for st in starts:
        if st not in STARTS:
            raise _fail(f"starts: unknown start {st!r}; choose from {', '.join(STARTS)}")
    backends = _backends(data.get("backends", [""]))
    spacing = data.get("spacing", "paper")
    if spacing not in SPACINGS:
        raise _fail(f"spacing: expected one of {', '.join(SPACINGS)}, got {spacing!r}")
    raw_imp = data.get("impairments", {"none": {}})
    if not (isinstance(raw_imp, dict) and raw_imp):
        raise _fail("impairments: expected a table of named impairment sets")
    impairs = {str(k): _impair_set(str(k), v, dt) for k, v in raw_imp.items()}
    cells: list[Cell] = []
    for scen, start, backend, ctrl, (variant, overrides), (iname, imp) in itertools.product(
            scenarios, starts, backends, controllers, params.items(), impairs.items()):
        sc = get_scenario(scen)
        duration = numbers["duration"] or sc.duration
        if dt > duration:
            raise _fail(f"dt ({dt:g} s) exceeds the duration of {scen} ({duration:g} s)")
        for n in robots_raw or [sc.robots]:
            for seed in seeds:
                cells.append(Cell(scenario=scen, robots=n, seed=seed, duration=duration, dt=dt,
                                  controller=ctrl, variant=variant, params=overrides, jit=jit,
                                  start=start, backend=backend, impair_variant=iname,
                                  impair=imp, spacing=spacing))
                if len(cells) > _MAX_CELLS:
                    raise _fail(f"the spec spans more than {_MAX_CELLS} cells")
    keys = [c.key for c in cells]
    if len(set(keys)) != len(keys):
        raise _fail("two cells have the same settings (two parameter sets are equal?)")
    axes = {"scenarios": scenarios, "starts": starts, "backends": backends,
            "robots": robots_raw, "controllers": controllers, "params": list(params),
            "impairments": list(impairs), "seeds": seeds}
    return SweepSpec(name=str(data.get("name", name)), cells=tuple(cells), axes=axes)


def load_spec(path: Path) -> SweepSpec:
    """Read and check a ``.toml``, ``.yaml`` or ``.yml`` sweep spec.

    Raises
    ------
    ValueError
        If the file cannot be read or parsed, or the spec is invalid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            data: Any = tomllib.loads(text)
        elif suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            raise ValueError(f"{path}: a sweep spec is a .toml, .yaml or .yml file")
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None
    except Exception as exc:  # yaml.YAMLError and its subclasses
        raise ValueError(f"{path}: not valid YAML ({type(exc).__name__}: {exc})") from None
    try:
        return parse_spec(data, name=path.stem)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
