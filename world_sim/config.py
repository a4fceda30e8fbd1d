"""Settings of the world-sim process: :class:`WorldConfig`, checked when it is built."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from swarm_agent.bus import keys, schema
from swarm_agent.bus.faults import parse_faults
from swarm_agent.bus.session import DEFAULT_LEASE_MS
from swarm_agent.core import ControllerParams, RobotParams, Scenario
from swarm_agent.core.limits import check_team_size
from swarm_agent.core.roster import ROSTER_POLICIES

from .backends import parse_backends
from .step import DEFAULT_SENSOR_RANGE

__all__ = ["WorldConfig", "resolve_mode"]


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the world-sim process.

    Attributes
    ----------
    scenario : Scenario
        Start rule and default schedule (until the shape server's arrives).
    robots : int
        Team size; agents ``0 .. robots - 1`` are expected.
    mode : str
        ``"lockstep"`` or ``"realtime"``.
    duration, dt : float
        Length of the run and the step, s (real time: ``dt = 1 / rate``).
    seed : int
        Seed of random starts.
    team, connect : str
        Key namespace and router endpoint.
    params, robot : ControllerParams, RobotParams
        Recorded in the summary; ``robot`` also gives the geometry.
    sensor_range : float
        Range of the emulated closest-robot sensor, m.
    deadline_s : float
        Lockstep: longest wait for a tick's commands, s.
    resend_s : float
        Lockstep: re-publish a tick's messages after this long without all answers, s.
    wait_agents_s : float
        Bound on the wait for every agent's liveliness token before tick 0, s.
    cmd_timeout_s : float
        Real time: a command older than this is replaced by a stop, s.
    state_rate_hz : float
        Real time: the robots' states (each carrying its sensed reading) are published at
        this rate, every ``state_every`` steps, Hz; the world still steps every ``dt``.
        Default 10, the agents' default loop rate (``swarm run`` passes its
        ``--agent-rate``): a state published between two agent cycles is superseded
        before any agent reads it. At or above ``1 / dt``: every step. Lockstep publishes
        every step (each tick waits for its answers).
    lease_ms : int
        Zenoh transport lease, ms.
    backends : tuple of str
        ``--backend`` specs (:func:`world_sim.backends.parse_backends`); default all ideal.
    roster_policy : str
        Slots once agents are missing: ``"respace"`` or ``"hold"``
        (:mod:`swarm_agent.core.roster`).
    roster_period_s : float
        The roster is re-published at least this often, s (and at once on a change).
    faults : str or None
        Fault injection on received commands (:mod:`swarm_agent.bus.faults`; channel ``cmd``).
    """

    scenario: Scenario
    robots: int
    mode: str = "lockstep"
    duration: float = 300.0
    dt: float = 0.05
    seed: int = 0
    team: str = keys.DEFAULT_TEAM
    connect: str = "tcp/127.0.0.1:7447"
    params: ControllerParams = field(default_factory=ControllerParams)
    robot: RobotParams = field(default_factory=RobotParams)
    sensor_range: float = DEFAULT_SENSOR_RANGE
    deadline_s: float = 5.0
    resend_s: float = 0.5
    wait_agents_s: float = 60.0
    cmd_timeout_s: float = 0.5
    state_rate_hz: float = 10.0
    lease_ms: int = DEFAULT_LEASE_MS
    backends: tuple[str, ...] = ()
    roster_policy: str = "respace"
    roster_period_s: float = 1.0
    faults: str | None = None

    def __post_init__(self) -> None:
        keys.validate_team(self.team)
        if self.faults is not None:
            parse_faults(self.faults)  # raises ValueError with the reason
        if self.roster_policy not in ROSTER_POLICIES:
            raise ValueError(f"WorldConfig.roster_policy must be one of {ROSTER_POLICIES}, "
                             f"got {self.roster_policy!r}")
        check_team_size(self.robots)
        if self.mode not in schema.MODES:
            raise ValueError(f"WorldConfig.mode must be one of {schema.MODES}, got {self.mode!r}")
        for name, lo, hi in (("duration", 1e-6, 1e7), ("dt", 1e-4, 10.0),
                             ("sensor_range", 0.0, 1e4), ("deadline_s", 1e-3, 3600.0),
                             ("resend_s", 1e-3, 3600.0), ("wait_agents_s", 0.0, 3600.0),
                             ("cmd_timeout_s", 1e-3, 3600.0), ("roster_period_s", 0.01, 3600.0),
                             ("state_rate_hz", 1e-3, 1e6)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"WorldConfig.{name} must be in [{lo}, {hi}], got {v!r}")
        team = parse_backends(self.backends, self.robots)
        if self.mode == "lockstep" and "ros2" in team.kinds:
            raise ValueError("WorldConfig.mode: a ros2 robot moves in wall-clock time; "
                             "use mode 'realtime'")

    @property
    def state_every(self) -> int:
        """Steps between two publications of the states.

        1 in lockstep, else ``round(1 / (dt * state_rate_hz))``, at least 1.
        """
        if self.mode == "lockstep":
            return 1
        return max(1, round(1.0 / (self.dt * self.state_rate_hz)))


def resolve_mode(mode: str | None, backends: tuple[str, ...], robots: int) -> str:
    """``lockstep`` when every backend follows simulated time, ``realtime`` otherwise.

    An explicit mode is kept (WorldConfig rejects lockstep with real robots).
    """
    if mode not in (None, "auto"):
        return str(mode)
    kinds = parse_backends(backends, robots).kinds
    return "realtime" if "ros2" in kinds else "lockstep"
