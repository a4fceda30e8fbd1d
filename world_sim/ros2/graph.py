"""The ROS 2 graph on Zenoh: rmw_zenoh's liveliness tokens for our node, publishers, subscribers.

rmw_zenoh builds its graph (``ros2 topic list``, ``ros2 node list``) from liveliness tokens
under ``@ros2_lv``, one per node and per publisher/subscription. Pure Python, no zenoh
import. Format (``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``, ``Entity::Entity`` and
``Entity::make(keyexpr)``, checked at two commits, docs/hardware.md)::

    @ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<namespace>/<node>
            [/<topic>/<dds type>/<type hash>/<qos>]

Names are "mangled": every ``/`` becomes ``%`` (so the empty namespace ``/`` is ``%``).
The QoS chunk is ``reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,
lifespan_ns:liveliness,lease_s,lease_ns``; an empty field means the reader's default. The
defaults changed between releases (durability was TRANSIENT_LOCAL in 2024, VOLATILE later),
so every policy we set is written out explicitly; only the infinite durations are left
empty (infinite in every release).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .wire import TYPES

__all__ = [
    "ADMIN_SPACE",
    "QOS_CMD",
    "Qos",
    "endpoint_token",
    "mangle",
    "node_token",
    "parse_token",
]

#: Admin space of rmw_zenoh's liveliness tokens.
ADMIN_SPACE = "@ros2_lv"
_KINDS = ("NN", "MP", "MS")
# rmw_qos_*_policy_e values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
LIVELINESS_AUTOMATIC = 1


def mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: every ``/`` becomes ``%``."""
    return name.replace("/", "%")


@dataclass(frozen=True)
class Qos:
    """The QoS policies a token announces (infinite deadline, lifespan and lease)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10

    def __post_init__(self) -> None:
        if self.reliability not in (RELIABLE, BEST_EFFORT):
            raise ValueError(f"Qos.reliability must be 1 or 2, got {self.reliability!r}")
        if self.durability not in (TRANSIENT_LOCAL, VOLATILE):
            raise ValueError(f"Qos.durability must be 1 or 2, got {self.durability!r}")
        if self.history not in (KEEP_LAST, KEEP_ALL):
            raise ValueError(f"Qos.history must be 1 or 2, got {self.history!r}")
        if not (isinstance(self.depth, int) and 1 <= self.depth <= 10_000):
            raise ValueError(f"Qos.depth must be in [1, 10000], got {self.depth!r}")

    def keyexpr(self) -> str:
        """The token's QoS chunk (``qos_to_keyexpr``), every set policy explicit."""
        return (f"{self.reliability}:{self.durability}:{self.history},{self.depth}:,:,:"
                f"{LIVELINESS_AUTOMATIC},,")


#: QoS of our cmd_vel publisher and odometry subscriber: ROS 2's default profile.
QOS_CMD = Qos()


def _check(domain: int, zid: str, nid: int) -> None:
    if not (isinstance(domain, int) and 0 <= domain <= 232):
        raise ValueError(f"ROS domain id must be in [0, 232], got {domain!r}")
    if not re.fullmatch(r"[0-9a-f]{1,32}", zid):
        raise ValueError(f"zid must be a Zenoh id in lowercase hex, got {zid!r}")
    if not (isinstance(nid, int) and nid >= 0):
        raise ValueError(f"node id must be >= 0, got {nid!r}")


def _node_part(node: str, namespace: str, enclave: str) -> str:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", node):
        raise ValueError(f"bad ROS 2 node name {node!r}")
    if not namespace.startswith("/") or not enclave.startswith("/"):
        raise ValueError("namespace and enclave must start with '/'")
    return f"{mangle(enclave)}/{mangle(namespace)}/{node}"


def node_token(*, domain: int, zid: str, nid: int, node: str, namespace: str = "/",
               enclave: str = "/") -> str:
    """Liveliness key of a node (``NN``); rmw_zenoh gives a node its own id as entity id."""
    _check(domain, zid, nid)
    return f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{nid}/NN/{_node_part(node, namespace, enclave)}"


def endpoint_token(kind: str, *, domain: int, zid: str, nid: int, eid: int, node: str,
                   topic: str, type_name: str, qos: Qos = QOS_CMD, namespace: str = "/",
                   enclave: str = "/") -> str:
    """Liveliness key of a publisher (``kind="MP"``) or subscription (``"MS"``).

    Parameters
    ----------
    topic : str
        Fully qualified topic name, e.g. ``/robot0/cmd_vel``.
    type_name : str
        A key of :data:`world_sim.ros2.wire.TYPES` (gives the DDS name and the RIHS01 hash).

    Raises
    ------
    ValueError
        On a bad kind, ids, names or an unknown type.
    """
    if kind not in ("MP", "MS"):
        raise ValueError(f"kind must be MP or MS, got {kind!r}")
    _check(domain, zid, nid)
    if not (isinstance(eid, int) and eid >= 0):
        raise ValueError(f"entity id must be >= 0, got {eid!r}")
    if not topic.startswith("/") or "//" in topic or topic.endswith("/") or any(
            c in topic for c in "*$?#%"):
        raise ValueError(f"bad ROS 2 topic name {topic!r}")
    t = TYPES.get(type_name)
    if t is None:
        raise ValueError(f"unknown type {type_name!r}; known: {', '.join(TYPES)}")
    return (f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{eid}/{kind}/"
            f"{_node_part(node, namespace, enclave)}/{mangle(topic)}/{mangle(t.dds_name)}/"
            f"{mangle(t.rihs01)}/{qos.keyexpr()}")


def parse_token(key: str) -> dict[str, object]:
    """Parse a token as rmw_zenoh's ``Entity::make(keyexpr)`` does (for tests and tools).

    Returns
    -------
    dict
        ``domain, zid, nid, eid, kind, enclave, namespace, node`` and, for MP/MS,
        ``topic, type, hash`` (demangled) and ``qos`` (dict of the explicit fields).

    Raises
    ------
    ValueError
        Where rmw_zenoh would reject the token (it logs and ignores it).
    """
    parts = key.split("/")
    if len(parts) < 9 or any(p == "" for p in parts):
        raise ValueError(f"a token needs at least 9 non-empty parts, got {key!r}")
    if parts[0] != ADMIN_SPACE:
        raise ValueError(f"not in the admin space {ADMIN_SPACE}: {key!r}")
    kind = parts[5]
    if kind not in (*_KINDS, "SS", "SC"):
        raise ValueError(f"invalid entity {kind!r}")
    out: dict[str, object] = {
        "domain": int(parts[1]), "zid": parts[2], "nid": parts[3], "eid": parts[4],
        "kind": kind, "enclave": parts[6].replace("%", "/"),
        "namespace": parts[7].replace("%", "/"), "node": parts[8].replace("%", "/")}
    if kind == "NN":
        return out
    if len(parts) < 13:
        raise ValueError(f"a {kind} token needs 13 parts, got {len(parts)}")
    q = parts[12].split(":")
    if len(q) < 6:
        raise ValueError(f"QoS chunk {parts[12]!r} has {len(q)} of 6 fields")
    hist, deadline, life, live = (x.split(",") for x in q[2:6])
    if len(hist) < 2 or len(deadline) < 2 or len(life) < 2 or len(live) < 3:
        raise ValueError(f"QoS chunk {parts[12]!r} lacks a component")
    fields = {"reliability": q[0], "durability": q[1], "history": hist[0], "depth": hist[1],
              "liveliness": live[0]}
    for name, allowed in (("reliability", "01234"), ("durability", "0123"),
                          ("history", "0123"), ("liveliness", "01234")):
        v = fields[name]
        if v and v not in allowed:
            raise ValueError(f"QoS {name} {v!r} is not an rmw value")
    for v in (hist[1], *deadline, *life, *live[1:]):
        if v and not v.isdigit():
            raise ValueError(f"QoS number {v!r} is not numeric")
    out.update(topic=parts[9].replace("%", "/"), type=parts[10].replace("%", "/"),
               hash=parts[11].replace("%", "/"),
               qos={k: int(v) for k, v in fields.items() if v})
    return out
