"""Process configuration files (JSON or TOML) shared by the agent, world-sim and shape server.

A file holds a flat table of the process's options (``team``, ``connect``, ...) and
optionally a ``controller`` and a ``robot`` table with :class:`ControllerParams` and
:class:`RobotParams` fields. Flags given on the command line win over the file.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .core import ControllerParams, RobotParams

__all__ = ["load_config_file", "merge_options", "params_from", "params_to_dict"]


def load_config_file(path: str | Path | None) -> dict[str, Any]:
    """Read a ``.json`` or ``.toml`` config file; an empty dict for None.

    Raises
    ------
    ValueError
        If the file is unreadable, malformed or not a table; the message names the file.
    """
    if path is None:
        return {}
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
        if p.suffix.lower() == ".toml":
            import tomllib  # here: an agent given JSON (the launcher's) never loads it

            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read config file {p}: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"config file {p} must hold a table of options")
    return data


def merge_options(
    file_options: dict[str, Any], flags: dict[str, Any], *, allowed: set[str]
) -> dict[str, Any]:
    """Merge file options and flags (flags that are not None win).

    Raises
    ------
    ValueError
        If the file names an option outside ``allowed`` (typos fail loudly).
    """
    unknown = set(file_options) - allowed
    if unknown:
        raise ValueError(f"unknown config option(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    out = dict(file_options)
    out.update({k: v for k, v in flags.items() if v is not None})
    return out


def params_from(options: dict[str, Any]) -> tuple[ControllerParams, RobotParams]:
    """Build the controller and robot settings from the ``controller``/``robot`` tables."""
    ctrl, rob = options.get("controller", {}), options.get("robot", {})
    if not isinstance(ctrl, dict) or not isinstance(rob, dict):
        raise ValueError("config 'controller' and 'robot' must be tables")
    try:
        return ControllerParams(**ctrl), RobotParams(**rob)
    except TypeError as exc:  # an unknown field name
        raise ValueError(f"bad controller/robot config: {exc}") from exc


def params_to_dict(params: ControllerParams, robot: RobotParams) -> dict[str, Any]:
    """Return the ``controller`` and ``robot`` tables of a config file."""
    return {"controller": asdict(params), "robot": asdict(robot)}
