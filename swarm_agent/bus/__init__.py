"""Messaging layer: key expressions, msgpack schemas and Zenoh sessions (docs/protocol.md)."""

from . import keys, schema, session
from .drops import DropCounter
from .schema import SCHEMA_VERSION, SchemaError

__all__ = ["SCHEMA_VERSION", "DropCounter", "SchemaError", "keys", "schema", "session"]
