"""Messaging layer: key expressions, msgpack schemas and Zenoh sessions (docs/protocol.md).

Importing the package does not import zenoh: :mod:`.keys`, :mod:`.schema`, :mod:`.drops`
and :mod:`.inbound` are pure, so that a pure module (the agent's input latch) can use them.
:mod:`.session` (zenoh) is loaded on first use of ``swarm_agent.bus.session``.
"""

from typing import Any

from . import keys, schema
from .drops import DropCounter
from .schema import SCHEMA_VERSION, SchemaError

__all__ = ["SCHEMA_VERSION", "DropCounter", "SchemaError", "keys", "schema", "session"]


def __getattr__(name: str) -> Any:
    if name == "session":
        import importlib

        return importlib.import_module(f"{__name__}.session")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
