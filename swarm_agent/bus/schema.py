"""msgpack payloads of the swarm bus, schema version 1 (docs/protocol.md).

Every payload is a msgpack map with string keys, a schema version ``"v": 1`` and field
names that carry their unit (``_m``, ``_rad``, ``_m_s``, ``_s``). Floats travel as float64
so that values survive bit-exactly. ``decode_*`` validates everything it reads (types,
finite numbers, ranges, sizes) and raises :class:`SchemaError`; receivers drop the message
and count it with :class:`DropCounter`.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import msgpack

from swarm_agent.core import ShapeSchedule

from .keys import MAX_ROBOT_ID

__all__ = [
    "MAX_PAYLOAD",
    "MODES",
    "SCHEMA_VERSION",
    "CmdDiag",
    "CmdMsg",
    "HealthMsg",
    "Reading",
    "SchemaError",
    "SensedMsg",
    "ShapeMsg",
    "ShapeSetRequest",
    "StateMsg",
    "StopMsg",
    "TickMsg",
    "decode_cmd",
    "decode_health",
    "decode_sensed",
    "decode_shape",
    "decode_shape_set",
    "decode_state",
    "decode_stop",
    "decode_tick",
    "encode_cmd",
    "encode_health",
    "encode_sensed",
    "encode_shape",
    "encode_shape_set",
    "encode_state",
    "encode_stop",
    "encode_tick",
]

SCHEMA_VERSION = 1
#: Largest payload a receiver accepts, bytes.
MAX_PAYLOAD = 4096
MODES = ("lockstep", "realtime")

_POS = 1e5  # |x|, |y| bound, m
_ANGLE = 100.0  # |theta|, |phi| bound, rad
_WHEEL = 20.0  # |v| bound, m/s (RobotParams.wheel_max_speed's upper limit)
_TIME = 1e9  # |t|, s
_MAX_K = 2**53
_MAX_DICT = 32
_MAX_STR = 64
#: Containers nested inside the top-level map: a command's ``diag`` map holding lists is 2.
_MAX_DEPTH = 2
#: Elements of all the containers inside one payload's top-level map, together.
_MAX_ITEMS = 256

Pair = tuple[float, float]
Triple = tuple[float, float, float]


class SchemaError(ValueError):
    """A payload that does not match its schema."""


class Reading(NamedTuple):
    """A range-sensor reading: the closest robot within ``range_m`` (None: nothing in range)."""

    obstacle: Pair | None
    range_m: float


class StateMsg(NamedTuple):
    """A robot's true state at tick ``k`` (``swarm/{team}/robot/{id}/state``).

    ``sensed`` optionally carries the robot's own range-sensor reading for the same tick, in
    place of a separate :class:`SensedMsg` (one message fewer per robot and tick); the
    world-sim always sends it. None: the reading travels on ``.../sensed``.

    ``src`` and ``seq`` name the publisher (its session id) and count its messages on this
    key; a receiver that sees two live sources on one key reports a conflicting publisher
    (:class:`swarm_agent.bus.inbound.SourceWatch`). None: not sent.
    """

    id: int
    k: int
    t: float
    stamp: float
    q: Triple
    wheels: Pair
    phi: float
    sensed: Reading | None = None
    src: str | None = None
    seq: int | None = None


class SensedMsg(NamedTuple):
    """The closest robot a robot's range sensor reports (``.../sensed``)."""

    id: int
    k: int
    t: float
    stamp: float
    obstacle: Pair | None
    range_m: float


class CmdDiag(NamedTuple):
    """Controller diagnostics carried by a command (NaN where the sender sent nil)."""

    q_d: Triple
    sigma2_err: Triple
    sigma3_err: Triple
    lam2: Triple
    lam3: Triple
    contrib: Triple
    task1_active: bool
    saturated: bool
    invalid: bool
    raw_peak: float
    gain_bounded: bool = False


class CmdMsg(NamedTuple):
    """A robot's wheel command for tick ``k`` (``.../cmd``); ``src``, ``seq`` as in StateMsg."""

    id: int
    k: int
    t: float
    stamp: float
    wheels: Pair
    drops: int
    diag: CmdDiag | None
    src: str | None = None
    seq: int | None = None


class HealthMsg(NamedTuple):
    """A process's health report (``.../diag``)."""

    id: int
    role: str
    stamp: float
    zid: str
    mode: str
    drops: dict[str, int]
    counters: dict[str, int]
    timing: dict[str, float]


class ShapeMsg(NamedTuple):
    """The formation's schedule (``swarm/{team}/shape``); ``seq`` grows on each change."""

    seq: int
    stamp: float
    schedule: ShapeSchedule


class TickMsg(NamedTuple):
    """The team clock (``swarm/{team}/tick``)."""

    k: int
    t: float
    stamp: float
    dt: float
    robots: int
    mode: str
    final: bool


class StopMsg(NamedTuple):
    """The team's emergency stop (``swarm/{team}/stop``).

    ``engaged`` True latches every receiver into zero wheel speeds; False releases it.
    """

    engaged: bool
    stamp: float
    source: str
    reason: str


class ShapeSetRequest(NamedTuple):
    """Target values of a live reshaping (payload of a ``shape/set`` query).

    ``center_x``, ``center_y`` (m), ``rotation`` (rad) and ``star_lobes`` (the star's
    number of lobes, 0-64) change at once (the schedule has no ramp for them); None keeps
    a value.
    """

    a: float | None
    b: float | None
    m: float | None
    star_offset: float | None
    ramp_s: float
    center_x: float | None = None
    center_y: float | None = None
    rotation: float | None = None
    star_lobes: int | None = None


# ---------------------------------------------------------------------------- helpers


def _pack(body: dict[str, Any]) -> bytes:
    return msgpack.packb({"v": SCHEMA_VERSION, **body}, use_bin_type=True)


def _unpack(payload: bytes, kind: str) -> dict[str, Any]:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise SchemaError(f"{kind}: payload must be bytes")
    if len(payload) > MAX_PAYLOAD:
        raise SchemaError(f"{kind}: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    try:
        data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise SchemaError(f"{kind}: not msgpack ({type(exc).__name__})") from exc
    if not isinstance(data, dict):
        raise SchemaError(f"{kind}: payload must be a map")
    if len(data) > _MAX_DICT:
        raise SchemaError(f"{kind}: map has {len(data)} keys, at most {_MAX_DICT}")
    v = data.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:  # 1.0 and True are not versions
        raise SchemaError(f"{kind}: unsupported schema version {v!r} (expected the integer "
                          f"{SCHEMA_VERSION})")
    for value in data.values():
        if type(value) is dict or type(value) is list:
            _check_nesting(data, kind)
            break
    return data


def _check_nesting(data: dict[str, Any], kind: str) -> None:
    """Bound the nesting and the size of every field, known or extra (unknown) ones."""
    budget = _MAX_ITEMS
    stack: list[tuple[Any, int]] = [(v, 1) for v in data.values()
                                    if type(v) is dict or type(v) is list]
    while stack:
        x, depth = stack.pop()
        if depth > _MAX_DEPTH:
            raise SchemaError(f"{kind}: fields nest deeper than {_MAX_DEPTH} levels")
        budget -= len(x)
        if budget < 0:
            raise SchemaError(f"{kind}: fields hold more than {_MAX_ITEMS} elements")
        items = x.values() if type(x) is dict else x
        stack.extend((v, depth + 1) for v in items if type(v) is dict or type(v) is list)


def _number(x: Any, key: str, lo: float, hi: float, nil: bool) -> float:
    if type(x) is float and lo <= x <= hi:  # the common case, fast (NaN fails the compare)
        return x
    if x is None and nil:
        return math.nan
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise SchemaError(f"{key} must be a number, got {type(x).__name__}")
    x = float(x)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise SchemaError(f"{key} must be finite and in [{lo}, {hi}], got {x!r}")
    return x


def _float(d: dict[str, Any], key: str, lo: float, hi: float, *, nil: bool = False) -> float:
    return _number(d.get(key), key, lo, hi, nil)


def _int(d: dict[str, Any], key: str, lo: int, hi: int) -> int:
    x = d.get(key)
    if isinstance(x, bool) or not isinstance(x, int) or not lo <= x <= hi:
        raise SchemaError(f"{key} must be an integer in [{lo}, {hi}], got {x!r}")
    return x


def _bool(d: dict[str, Any], key: str) -> bool:
    x = d.get(key)
    if not isinstance(x, bool):
        raise SchemaError(f"{key} must be a boolean, got {x!r}")
    return x


def _str(d: dict[str, Any], key: str, allowed: tuple[str, ...] | None = None) -> str:
    x = d.get(key)
    if not isinstance(x, str) or len(x) > _MAX_STR or (allowed is not None and x not in allowed):
        want = f"one of {allowed}" if allowed else f"a string of at most {_MAX_STR} characters"
        raise SchemaError(f"{key} must be {want}, got {x!r}")
    return x


def _triple(d: dict[str, Any], key: str, lo: float, hi: float) -> Triple:
    x = d.get(key)
    if not isinstance(x, list) or len(x) != 3:
        raise SchemaError(f"{key} must be a list of 3 numbers")
    return (_number(x[0], f"{key}[0]", lo, hi, True), _number(x[1], f"{key}[1]", lo, hi, True),
            _number(x[2], f"{key}[2]", lo, hi, True))


def _num_map(d: dict[str, Any], key: str, *, integer: bool) -> dict[str, Any]:
    x = d.get(key, {})
    if not isinstance(x, dict) or len(x) > _MAX_DICT:
        raise SchemaError(f"{key} must be a map of at most {_MAX_DICT} entries")
    out: dict[str, Any] = {}
    for name in x:
        if not isinstance(name, str) or len(name) > _MAX_STR:
            raise SchemaError(f"{key} keys must be short strings")
        out[name] = (_int(x, name, 0, _MAX_K) if integer
                     else _float(x, name, -_TIME, _TIME, nil=True))
    return out


def _source(d: dict[str, Any]) -> tuple[str | None, int | None]:
    """The optional ``src`` (publisher session id) and ``seq`` (its message count)."""
    src = None if d.get("src") is None else _str(d, "src")
    seq = None if d.get("seq") is None else _int(d, "seq", 0, _MAX_K)
    return src, seq


def _put_source(body: dict[str, Any], src: str | None, seq: int | None) -> None:
    if src is not None:
        body["src"] = src[:_MAX_STR]
    if seq is not None:
        body["seq"] = int(seq)


def _nil(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _head(d: dict[str, Any]) -> tuple[int, int, float, float]:
    return (_int(d, "id", 0, MAX_ROBOT_ID), _int(d, "k", 0, _MAX_K),
            _float(d, "t_s", -_TIME, _TIME), _float(d, "stamp_s", 0.0, 1e11))


# ---------------------------------------------------------------------------- state


def _encode_reading(r: Reading) -> dict[str, Any]:
    ob = r.obstacle
    return {"found": ob is not None, "x_m": None if ob is None else float(ob[0]),
            "y_m": None if ob is None else float(ob[1]), "range_m": float(r.range_m)}


def _decode_reading(d: dict[str, Any]) -> Reading:
    found = _bool(d, "found")
    range_m = _float(d, "range_m", 0.0, 1e4)
    if found:
        return Reading((_float(d, "x_m", -_POS, _POS), _float(d, "y_m", -_POS, _POS)), range_m)
    if d.get("x_m") is not None or d.get("y_m") is not None:
        raise SchemaError("x_m and y_m must be nil when found is false")
    return Reading(None, range_m)


def encode_state(msg: StateMsg) -> bytes:
    """Pack a :class:`StateMsg` (with the ``sensed`` map when it carries a reading)."""
    body: dict[str, Any] = {
        "id": int(msg.id), "k": int(msg.k), "t_s": float(msg.t), "stamp_s": float(msg.stamp),
        "x_m": float(msg.q[0]), "y_m": float(msg.q[1]), "theta_rad": float(msg.q[2]),
        "v_l_m_s": float(msg.wheels[0]), "v_r_m_s": float(msg.wheels[1]),
        "phi_rad": float(msg.phi),
    }
    if msg.sensed is not None:
        body["sensed"] = _encode_reading(msg.sensed)
    _put_source(body, msg.src, msg.seq)
    return _pack(body)


def decode_state(payload: bytes) -> StateMsg:
    """Unpack and validate a state payload; raises :class:`SchemaError`."""
    d = _unpack(payload, "state")
    i, k, t, stamp = _head(d)
    q = (_float(d, "x_m", -_POS, _POS), _float(d, "y_m", -_POS, _POS),
         _float(d, "theta_rad", -_ANGLE, _ANGLE))
    w = (_float(d, "v_l_m_s", -_WHEEL, _WHEEL), _float(d, "v_r_m_s", -_WHEEL, _WHEEL))
    raw = d.get("sensed")
    reading = None
    if raw is not None:
        if not isinstance(raw, dict) or len(raw) > _MAX_DICT:
            raise SchemaError("sensed must be a map")
        try:
            reading = _decode_reading(raw)
        except SchemaError as exc:
            raise SchemaError(f"sensed: {exc}") from None
    return StateMsg(i, k, t, stamp, q, w, _float(d, "phi_rad", -_ANGLE, _ANGLE), reading,
                    *_source(d))


# ---------------------------------------------------------------------------- sensed


def encode_sensed(msg: SensedMsg) -> bytes:
    """Pack a :class:`SensedMsg`; ``found`` is false and x, y nil when nothing is in range."""
    return _pack({
        "id": int(msg.id), "k": int(msg.k), "t_s": float(msg.t), "stamp_s": float(msg.stamp),
        **_encode_reading(Reading(msg.obstacle, msg.range_m)),
    })


def decode_sensed(payload: bytes) -> SensedMsg:
    """Unpack and validate a sensed payload; raises :class:`SchemaError`."""
    d = _unpack(payload, "sensed")
    i, k, t, stamp = _head(d)
    r = _decode_reading(d)
    return SensedMsg(i, k, t, stamp, r.obstacle, r.range_m)


# ---------------------------------------------------------------------------- cmd


def encode_cmd(msg: CmdMsg) -> bytes:
    """Pack a :class:`CmdMsg`; non-finite diagnostics travel as nil."""
    body: dict[str, Any] = {
        "id": int(msg.id), "k": int(msg.k), "t_s": float(msg.t), "stamp_s": float(msg.stamp),
        "v_l_m_s": float(msg.wheels[0]), "v_r_m_s": float(msg.wheels[1]),
        "drops": int(msg.drops),
    }
    g = msg.diag
    if g is not None:
        body["diag"] = {
            **{name: [_nil(x) for x in getattr(g, name)]
               for name in ("q_d", "sigma2_err", "sigma3_err", "lam2", "lam3", "contrib")},
            "task1_active": bool(g.task1_active), "saturated": bool(g.saturated),
            "invalid": bool(g.invalid), "raw_peak_m_s": _nil(g.raw_peak),
            "gain_bounded": bool(g.gain_bounded),
        }
    _put_source(body, msg.src, msg.seq)
    return _pack(body)


def decode_cmd(payload: bytes) -> CmdMsg:
    """Unpack and validate a command payload; raises :class:`SchemaError`."""
    d = _unpack(payload, "cmd")
    i, k, t, stamp = _head(d)
    w = (_float(d, "v_l_m_s", -_WHEEL, _WHEEL), _float(d, "v_r_m_s", -_WHEEL, _WHEEL))
    drops = _int(d, "drops", 0, _MAX_K)
    raw = d.get("diag")
    diag = None
    if raw is not None:
        if not isinstance(raw, dict) or len(raw) > _MAX_DICT:
            raise SchemaError("diag must be a map")
        diag = CmdDiag(
            q_d=_triple(raw, "q_d", -_POS, _POS),
            sigma2_err=_triple(raw, "sigma2_err", -2 * _POS, 2 * _POS),
            sigma3_err=_triple(raw, "sigma3_err", -2 * _POS, 2 * _POS),
            lam2=_triple(raw, "lam2", 0.0, 1e3),
            lam3=_triple(raw, "lam3", 0.0, 1e3),
            contrib=_triple(raw, "contrib", 0.0, 1e6),
            task1_active=_bool(raw, "task1_active"),
            saturated=_bool(raw, "saturated"),
            invalid=_bool(raw, "invalid"),
            raw_peak=_float(raw, "raw_peak_m_s", 0.0, 1e12, nil=True),
            gain_bounded=_bool(raw, "gain_bounded") if "gain_bounded" in raw else False,
        )
    return CmdMsg(i, k, t, stamp, w, drops, diag, *_source(d))


# ---------------------------------------------------------------------------- health


def encode_health(msg: HealthMsg) -> bytes:
    """Pack a :class:`HealthMsg`."""
    return _pack({
        "id": int(msg.id), "role": msg.role, "stamp_s": float(msg.stamp), "zid": msg.zid,
        "mode": msg.mode, "drops": {k: int(v) for k, v in msg.drops.items()},
        "counters": {k: int(v) for k, v in msg.counters.items()},
        "timing": {k: _nil(v) for k, v in msg.timing.items()},
    })


def decode_health(payload: bytes) -> HealthMsg:
    """Unpack and validate a health payload; raises :class:`SchemaError`."""
    d = _unpack(payload, "diag")
    return HealthMsg(
        id=_int(d, "id", 0, MAX_ROBOT_ID), role=_str(d, "role"),
        stamp=_float(d, "stamp_s", 0.0, 1e11), zid=_str(d, "zid"),
        mode=_str(d, "mode", MODES), drops=_num_map(d, "drops", integer=True),
        counters=_num_map(d, "counters", integer=True),
        timing=_num_map(d, "timing", integer=False),
    )


# ---------------------------------------------------------------------------- shape


def encode_shape(msg: ShapeMsg) -> bytes:
    """Pack a :class:`ShapeMsg` (the schedule as :meth:`ShapeSchedule.to_dict`)."""
    return _pack({"seq": int(msg.seq), "stamp_s": float(msg.stamp),
                  "schedule": msg.schedule.to_dict()})


def decode_shape(payload: bytes) -> ShapeMsg:
    """Unpack and validate a shape payload; raises :class:`SchemaError`."""
    d = _unpack(payload, "shape")
    raw = d.get("schedule")
    if not (isinstance(raw, dict) and len(raw) <= _MAX_DICT
            and all(isinstance(k, str) for k in raw)):
        raise SchemaError("schedule must be a map with string keys")
    try:
        schedule = ShapeSchedule.from_dict(raw)
    except (TypeError, ValueError) as exc:
        raise SchemaError(f"schedule: {exc}") from exc
    return ShapeMsg(_int(d, "seq", 0, _MAX_K), _float(d, "stamp_s", 0.0, 1e11), schedule)


def encode_shape_set(req: ShapeSetRequest) -> bytes:
    """Pack a :class:`ShapeSetRequest` (nil where a parameter keeps its value)."""
    body: dict[str, Any] = {"a_m": req.a, "b_m": req.b, "m": req.m,
                            "star_offset_m": req.star_offset, "ramp_s": float(req.ramp_s)}
    for key, value in (("center_x_m", req.center_x), ("center_y_m", req.center_y),
                       ("rotation_rad", req.rotation)):
        if value is not None:  # absent, not nil: a request without them stays as before
            body[key] = float(value)
    if req.star_lobes is not None:
        body["star_lobes"] = int(req.star_lobes)
    return _pack(body)


def decode_shape_set(payload: bytes) -> ShapeSetRequest:
    """Unpack and validate a shape-set request; raises :class:`SchemaError`."""
    d = _unpack(payload, "shape/set")

    def opt(key: str, lo: float, hi: float) -> float | None:
        return None if d.get(key) is None else _float(d, key, lo, hi)

    return ShapeSetRequest(opt("a_m", 1e-6, 1e4), opt("b_m", 1e-6, 1e4), opt("m", 0.05, 20.0),
                           opt("star_offset_m", -1e4, 1e4), _float(d, "ramp_s", 0.0, 1e6),
                           opt("center_x_m", -1e4, 1e4), opt("center_y_m", -1e4, 1e4),
                           opt("rotation_rad", -_ANGLE, _ANGLE),
                           None if d.get("star_lobes") is None else _int(d, "star_lobes", 0, 64))


# ---------------------------------------------------------------------------- stop


def encode_stop(msg: StopMsg) -> bytes:
    """Pack a :class:`StopMsg`."""
    return _pack({"engaged": bool(msg.engaged), "stamp_s": float(msg.stamp),
                  "source": msg.source[:_MAX_STR], "reason": msg.reason[:_MAX_STR]})


def decode_stop(payload: bytes) -> StopMsg:
    """Unpack and validate a stop payload; raises :class:`SchemaError`."""
    d = _unpack(payload, "stop")
    return StopMsg(_bool(d, "engaged"), _float(d, "stamp_s", 0.0, 1e11), _str(d, "source"),
                   _str(d, "reason"))


# ---------------------------------------------------------------------------- tick


def encode_tick(msg: TickMsg) -> bytes:
    """Pack a :class:`TickMsg`."""
    return _pack({"k": int(msg.k), "t_s": float(msg.t), "stamp_s": float(msg.stamp),
                  "dt_s": float(msg.dt), "robots": int(msg.robots), "mode": msg.mode,
                  "final": bool(msg.final)})


def decode_tick(payload: bytes) -> TickMsg:
    """Unpack and validate a tick payload; raises :class:`SchemaError`."""
    d = _unpack(payload, "tick")
    return TickMsg(_int(d, "k", 0, _MAX_K), _float(d, "t_s", -_TIME, _TIME),
                   _float(d, "stamp_s", 0.0, 1e11), _float(d, "dt_s", 1e-6, 1e3),
                   _int(d, "robots", 1, MAX_ROBOT_ID + 1), _str(d, "mode", MODES),
                   _bool(d, "final"))
