"""Persistence of the TS rule base: the JSON data file shipped in the package."""

from __future__ import annotations

import json
from pathlib import Path

from .core.fuzzy import RuleBase

__all__ = ["DEFAULT_RULEBASE", "dump_rulebase", "load_rulebase"]

DEFAULT_RULEBASE = "rulebase.json"

#: The shipped file, package data of :mod:`swarm_agent.core` (read as a plain file: the
#: package is always installed as a directory, and ``importlib.resources`` brings tempfile,
#: shutil, bz2, lzma and random into every agent process).
_SHIPPED = Path(__file__).with_name("core") / "data" / DEFAULT_RULEBASE


def load_rulebase(path: str | Path | None = None) -> RuleBase:
    """Load a rule base; the shipped one when ``path`` is None.

    Raises
    ------
    ValueError
        If the file is unreadable or malformed; the message names the file.
    """
    where = f"package data {DEFAULT_RULEBASE}" if path is None else str(path)
    try:
        text = _SHIPPED.read_text() if path is None else Path(path).read_text()
        return RuleBase.from_dict(json.loads(text))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"cannot load fuzzy rule base from {where}: {exc}") from exc


def dump_rulebase(rulebase: RuleBase) -> str:
    """Serialise a rule base to canonical JSON text (stable bytes for a given rule base)."""
    return json.dumps(rulebase.to_dict(), indent=1, sort_keys=True) + "\n"
