"""The agent: one robot's process (docs/architecture.md, "The agent").

- :mod:`.latch`: the pure input latch (ordering, freshness, staleness, identity from the
  key); no zenoh, tested with plain calls.
- :mod:`.node`: the node that wires the latch and the controller to the bus
  (:func:`run_agent`).
- :mod:`.config`: :class:`AgentConfig`.

Importing the package imports no zenoh: the node's names load on first use.
"""

from typing import TYPE_CHECKING, Any

from .latch import Held, InputLatch, Inputs, control_args

__all__ = ["RING_SIZE", "AgentConfig", "AgentNode", "Held", "InputLatch", "Inputs",
           "control_args", "run_agent"]

if TYPE_CHECKING:
    from .config import AgentConfig
    from .node import RING_SIZE, AgentNode, run_agent

_LAZY = {"AgentConfig": "config", "AgentNode": "node", "RING_SIZE": "node", "run_agent": "node"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
