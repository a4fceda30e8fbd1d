"""Key-expression scheme of the swarm bus (docs/protocol.md).

Every key lives under a team namespace so that several teams share one router::

    swarm/{team}/robot/{id}/state     world-sim -> agent {id} and its two neighbours
    swarm/{team}/robot/{id}/sensed    world-sim -> agent {id} only
    swarm/{team}/robot/{id}/cmd       agent {id} -> world-sim
    swarm/{team}/robot/{id}/diag      agent {id} -> monitors (health, drop counters)
    swarm/{team}/shape                shape server -> everyone (also a queryable)
    swarm/{team}/shape/set            queryable of the shape server (live reshaping)
    swarm/{team}/tick                 world-sim -> monitors (team clock)
    swarm/{team}/stop                 operator -> everyone (emergency stop, latched)
    swarm/{team}/alive/{role}/{id}    liveliness tokens
"""

from __future__ import annotations

import re

from swarm_agent.core.limits import MAX_ROBOTS

__all__ = [
    "CHANNELS",
    "DEFAULT_TEAM",
    "MAX_PROCESS_ID",
    "MAX_ROBOT_ID",
    "ROLES",
    "alive_key",
    "alive_wildcard",
    "parse_alive_key",
    "parse_robot_id",
    "parse_robot_key",
    "robot_key",
    "robot_wildcard",
    "shape_key",
    "shape_set_key",
    "stop_key",
    "tick_key",
    "validate_team",
]

#: Per-robot channels.
CHANNELS = ("state", "sensed", "cmd", "diag")
#: Roles that declare liveliness tokens.
ROLES = ("agent", "world", "shape", "launcher")
#: The team every command uses unless told otherwise (swarm run, swarm-agent, compose...).
DEFAULT_TEAM = "run"
#: Largest robot id the scheme accepts (four digits; the bound lives in core.limits).
MAX_ROBOT_ID = MAX_ROBOTS - 1

#: Largest id of a ``launcher`` token (a process id).
MAX_PROCESS_ID = 2**31 - 1

_TEAM_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
# The one canonical spelling of an id: decimal, no sign, no leading zero, no space.
_ID = r"(?:0|[1-9][0-9]{0,9})"
_ROBOT_RE = re.compile(rf"swarm/([A-Za-z0-9_-]{{1,64}})/robot/({_ID})/(state|sensed|cmd|diag)")
_ALIVE_RE = re.compile(rf"swarm/([A-Za-z0-9_-]{{1,64}})/alive/(agent|world|shape|launcher)/({_ID})")
_ID_RE = re.compile(_ID)


def validate_team(team: str) -> str:
    """Return ``team`` if it is a valid namespace: 1-64 of ``[A-Za-z0-9_-]``.

    Raises
    ------
    ValueError
        If the name would not make a single, wildcard-free key chunk.
    """
    if not isinstance(team, str) or not _TEAM_RE.fullmatch(team):
        raise ValueError(f"team must be 1-64 characters of [A-Za-z0-9_-], got {team!r}")
    return team


def _check_id(robot_id: int) -> int:
    ok = isinstance(robot_id, int) and not isinstance(robot_id, bool)
    if not (ok and 0 <= robot_id <= MAX_ROBOT_ID):
        raise ValueError(f"robot id must be an integer in [0, {MAX_ROBOT_ID}], got {robot_id!r}")
    return robot_id


def robot_key(team: str, robot_id: int, channel: str) -> str:
    """Key of one robot's channel, e.g. ``swarm/alpha/robot/3/state``."""
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    return f"swarm/{validate_team(team)}/robot/{_check_id(robot_id)}/{channel}"


def robot_wildcard(team: str, channel: str) -> str:
    """Key expression of one channel of every robot (world-sim and monitors only)."""
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {CHANNELS}, got {channel!r}")
    return f"swarm/{validate_team(team)}/robot/*/{channel}"


def parse_robot_id(text: str, *, limit: int = MAX_ROBOT_ID) -> int | None:
    """The id that ``text`` spells canonically, or None.

    The one parser of ids on the bus: keys, liveliness tokens and every receiver use it.
    Canonical means decimal digits, no sign, no leading zero, no space, and at most
    ``limit``; ``"01"``, ``"+1"``, ``" 1"`` and ``"10000"`` are not robot ids.
    """
    if not isinstance(text, str) or _ID_RE.fullmatch(text) is None:
        return None
    value = int(text)
    return value if value <= limit else None


def parse_robot_key(key: str) -> tuple[str, int, str] | None:
    """Split a robot key into ``(team, id, channel)``; None if it is not one.

    None also for an id that is not canonical (:func:`parse_robot_id`): a receiver drops
    and counts such a message, it never maps it to another robot.
    """
    m = _ROBOT_RE.fullmatch(key)
    if m is None:
        return None
    rid = parse_robot_id(m.group(2))
    return None if rid is None else (m.group(1), rid, m.group(3))


def shape_key(team: str) -> str:
    """Key of the formation's shape schedule."""
    return f"swarm/{validate_team(team)}/shape"


def shape_set_key(team: str) -> str:
    """Key of the shape server's queryable that retargets the formation."""
    return f"swarm/{validate_team(team)}/shape/set"


def stop_key(team: str) -> str:
    """Key of the team's emergency stop (``swarm stop``)."""
    return f"swarm/{validate_team(team)}/stop"


def tick_key(team: str) -> str:
    """Key of the world-sim's team clock."""
    return f"swarm/{validate_team(team)}/tick"


def alive_key(team: str, role: str, ident: str | int) -> str:
    """Liveliness token key, e.g. ``swarm/alpha/alive/agent/3``."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    text = str(ident)
    limit = MAX_PROCESS_ID if role == "launcher" else MAX_ROBOT_ID
    if isinstance(ident, bool) or parse_robot_id(text, limit=limit) is None:
        raise ValueError(f"liveliness id must be a canonical integer in [0, {limit}], "
                         f"got {ident!r}")
    return f"swarm/{validate_team(team)}/alive/{role}/{text}"


def alive_wildcard(team: str, role: str | None = None) -> str:
    """Key expression of every liveliness token of a team (or of one role)."""
    if role is not None and role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return f"swarm/{validate_team(team)}/alive/{role or '*'}/*"


def parse_alive_key(key: str) -> tuple[str, str, str] | None:
    """Split a liveliness key into ``(team, role, id)``; None if it is not one.

    The id is canonical (:func:`parse_robot_id`; a launcher's id is its process id, up to
    ``MAX_PROCESS_ID``): ``alive/agent/01`` is not robot 1's token, it is no token at all.
    """
    m = _ALIVE_RE.fullmatch(key)
    if m is None:
        return None
    limit = MAX_PROCESS_ID if m.group(2) == "launcher" else MAX_ROBOT_ID
    if parse_robot_id(m.group(3), limit=limit) is None:
        return None
    return m.group(1), m.group(2), m.group(3)
