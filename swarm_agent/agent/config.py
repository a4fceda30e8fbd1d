"""Settings of one agent process (:class:`AgentConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from swarm_agent.bus import keys, membership, schema
from swarm_agent.bus.faults import parse_faults
from swarm_agent.bus.session import DEFAULT_LEASE_MS, validate_endpoint
from swarm_agent.core import ControllerParams, RobotParams

__all__ = ["AgentConfig"]


@dataclass(frozen=True)
class AgentConfig:
    """Settings of one agent process.

    Attributes
    ----------
    robot_id : int
        This robot's id (its slot index).
    neighbors : tuple of int
        Ids of the ring neighbours ``(i - 1, i + 1)``.
    team : str
        Key namespace.
    connect : str
        Router endpoint.
    mode : str
        ``"lockstep"`` or ``"realtime"``.
    rate_hz : float
        Control loop rate in real-time mode, Hz.
    stale_s : float
        Age beyond which real-time data is treated as lost, s.
    ready_timeout_s : float
        Bound on the wait for the first shape message, s.
    health_period_s : float
        Period of the health report on ``.../diag``, s.
    params, robot : ControllerParams, RobotParams
        Controller and robot settings.
    rulebase : Path or None
        TS rule base file for ``gains="fuzzy"`` (None: the shipped one).
    lease_ms : int
        Zenoh transport lease, ms.
    shape_stale_s : float
        The shape is reported stale (``counters.shape_stale``) once no shape message has
        arrived for this long, s; the agent keeps using the last one.
    faults : str or None
        Fault injection on received messages (:mod:`swarm_agent.bus.faults` spec), for tests.
    """

    robot_id: int
    neighbors: tuple[int, int]
    team: str = keys.DEFAULT_TEAM
    connect: str = "tcp/127.0.0.1:7447"
    mode: str = "lockstep"
    rate_hz: float = 10.0
    stale_s: float = 0.5
    ready_timeout_s: float = 30.0
    health_period_s: float = 1.0
    params: ControllerParams = field(default_factory=ControllerParams)
    robot: RobotParams = field(default_factory=RobotParams)
    rulebase: Path | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    shape_stale_s: float = 3.0
    faults: str | None = None

    def __post_init__(self) -> None:
        if self.faults is not None:
            parse_faults(self.faults)  # raises ValueError with the reason
        keys.robot_key(self.team, self.robot_id, "state")  # validates team and id
        if len(self.neighbors) != 2:
            raise ValueError(f"AgentConfig.neighbors must hold 2 ids, got {self.neighbors!r}")
        for j in self.neighbors:
            keys.robot_key(self.team, j, "state")
        if self.robot_id in self.neighbors:
            raise ValueError(f"robot {self.robot_id} cannot be its own neighbour; give two other ids "
                             f"(got neighbours {self.neighbors})")
        validate_endpoint(self.connect)
        if self.mode not in schema.MODES:
            raise ValueError(f"AgentConfig.mode must be one of {schema.MODES}, got {self.mode!r}")
        for name, lo, hi in (("rate_hz", 0.1, 1000.0), ("stale_s", 1e-3, 60.0),
                             ("ready_timeout_s", 0.1, 3600.0), ("health_period_s", 0.05, 3600.0),
                             ("shape_stale_s", 0.01, 3600.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"AgentConfig.{name} must be in [{lo}, {hi}], got {v!r}")

    def subscriptions(self) -> list[str]:
        """Return the key expressions this agent subscribes to, without duplicates."""
        own = [keys.robot_key(self.team, self.robot_id, "state")]
        nb = [keys.robot_key(self.team, j, "state") for j in self.neighbors]
        rest = [keys.robot_key(self.team, self.robot_id, "sensed"), keys.shape_key(self.team),
                keys.stop_key(self.team), membership.roster_key(self.team)]
        return list(dict.fromkeys(own + nb + rest))
