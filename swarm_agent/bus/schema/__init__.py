"""msgpack payloads of the swarm bus, schema version 1 (docs/protocol.md).

Every payload is a msgpack map with string keys, a schema version ``"v": 1`` and field
names that carry their unit (``_m``, ``_rad``, ``_m_s``, ``_s``). Floats travel as float64
so that values survive bit-exactly. ``decode_*`` validates everything it reads (types,
finite numbers, ranges, sizes) and raises :class:`SchemaError`; receivers drop the message
and count it with :class:`DropCounter`.

The package's parts:

- :mod:`.wire`: the framing every payload shares and the field readers (a new payload,
  such as :mod:`swarm_agent.bus.membership`'s roster, is built from them);
- :mod:`.robot`: a robot's channels (``state``, ``sensed``, ``cmd``, ``diag``);
- :mod:`.team`: a team's channels (``shape`` and its ``shape/set`` query, ``stop``, ``tick``).

Callers use this package's names (``schema.encode_state``); the parts are an inside view.
"""

from .robot import (
    CmdDiag,
    CmdMsg,
    HealthMsg,
    Reading,
    SensedMsg,
    StateMsg,
    decode_cmd,
    decode_health,
    decode_sensed,
    decode_state,
    encode_cmd,
    encode_health,
    encode_sensed,
    encode_state,
)
from .team import (
    ShapeMsg,
    ShapeSetRequest,
    StopMsg,
    TickMsg,
    decode_shape,
    decode_shape_set,
    decode_stop,
    decode_tick,
    encode_shape,
    encode_shape_set,
    encode_stop,
    encode_tick,
)
from .wire import MAX_PAYLOAD, MODES, SCHEMA_VERSION, SchemaError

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
