"""The world-sim process: true robot states on the Zenoh bus.

It owns the poses: each robot moves through its backend (:mod:`world_sim.backends`:
``ideal`` integrates the wheel command exactly, ``pioneer`` emulates a Pioneer 3-DX,
``ros2`` drives a real ROS 2 robot), publishes every robot's reported state, and
emulates each robot's range sensor by publishing, to that robot only,
the closest robot within range. It records the same :class:`~world_sim.engine.TeamLog` as
the in-process simulator, so that :func:`world_sim.summary.summarize` applies unchanged.

Lockstep reproduces :func:`world_sim.engine.simulate` step for step: tick ``k`` is
published, every live agent answers with its command for ``k`` (re-sent every
``resend_s``), and the world advances; a command missing at the deadline is a stop.
Real time steps at a fixed rate and applies each robot's latest command, a stop once it is
older than ``cmd_timeout_s``.

Threads: in lockstep every received message is validated and stored in zenoh's receiving
thread, under the world's condition variable (``zenoh.handlers.Callback(...,
indirect=False)``), and the main thread sleeps until the last live agent's command for the
tick arrives (one wake-up per tick, not one per command). In real time the commands and
health reports wait in zenoh ring channels and each step takes them in one batch. The live
agents are tracked from liveliness changes, not re-parsed per message. That bus side
(subscriptions, publishers, liveliness, roster) is :class:`world_sim.world_bus.WorldBus`;
this module holds the configuration, the backends, the log and the two stepping loops.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from swarm_agent.bus import keys, schema
from swarm_agent.bus.faults import parse_faults
from swarm_agent.bus.session import DEFAULT_LEASE_MS, open_client
from swarm_agent.core import (
    ControllerParams,
    RobotParams,
    Scenario,
    closest_robot,
    pairwise_distances,
    shape_state,
    slot_angles,
    slots,
)
from swarm_agent.core.limits import check_team_size
from swarm_agent.core.roster import ROSTER_POLICIES

from .backends import BackendTeam, parse_backends
from .engine import DEFAULT_SENSOR_RANGE, TeamLog, initial_poses, sensed_in_belief
from .world_bus import WorldBus

__all__ = ["WorldConfig", "WorldResult", "run_world"]

_log = logging.getLogger("world_sim.process")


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
                             ("cmd_timeout_s", 1e-3, 3600.0), ("roster_period_s", 0.01, 3600.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"WorldConfig.{name} must be in [{lo}, {hi}], got {v!r}")
        team = parse_backends(self.backends, self.robots)
        if self.mode == "lockstep" and "ros2" in team.kinds:
            raise ValueError("WorldConfig.mode: a ros2 robot moves in wall-clock time; "
                             "use mode 'realtime'")


@dataclass
class WorldResult:
    """A finished run: the log and the runtime statistics (JSON-ready)."""

    log: TeamLog
    stats: dict[str, Any]


def _empty_log(T: int, n: int, dt: float) -> TeamLog:
    return TeamLog(
        t=(np.arange(T) * dt).astype(np.float64), q=np.empty((T, n, 3)), q_d=np.empty((T, n, 3)),
        wheels=np.empty((T, n, 2)), sigma2_err=np.empty((T, n, 3)),
        sigma3_err=np.empty((T, n, 3)), lam2=np.empty((T, n, 3)), lam3=np.empty((T, n, 3)),
        contrib=np.empty((T, n, 3)), task1_active=np.empty((T, n), bool),
        saturated=np.empty((T, n), bool), min_separation=np.empty(T),
        gain_bounded=np.zeros((T, n), bool),
    )


def _ms_stats(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}


def _record(log: TeamLog, k: int, q: np.ndarray, cmd: np.ndarray,
            diags: list[schema.CmdDiag | None], q_d_world: np.ndarray | None, contact: float,
            D: np.ndarray) -> None:
    """Store sample ``k`` as the in-process simulator does (NaN where no diagnostics).

    ``q_d_world`` (the slots) is needed, and given, only where a robot sent no diagnostics.
    """
    log.q[k], log.wheels[k] = q, cmd
    for i, g in enumerate(diags):
        if g is None:
            assert q_d_world is not None
            log.q_d[k, i] = q_d_world[i]
            for arr in (log.sigma2_err, log.sigma3_err, log.lam2, log.lam3, log.contrib):
                arr[k, i] = np.nan
            log.task1_active[k, i] = log.saturated[k, i] = False
            if log.gain_bounded is not None:
                log.gain_bounded[k, i] = False
            continue
        log.q_d[k, i], log.sigma2_err[k, i] = g.q_d, g.sigma2_err
        log.sigma3_err[k, i] = g.sigma3_err
        log.lam2[k, i], log.lam3[k, i], log.contrib[k, i] = g.lam2, g.lam3, g.contrib
        log.task1_active[k, i], log.saturated[k, i] = g.task1_active, g.saturated
        if log.gain_bounded is not None:
            log.gain_bounded[k, i] = g.gain_bounded
    log.min_separation[k] = D.min()
    if log.min_separation[k] < contact:
        ii, jj = np.nonzero(np.triu(contact > D, 1))
        log.overlap_pairs.update(zip(ii.tolist(), jj.tolist(), strict=True))


def _sleep_until(world: WorldBus, until: float, stop: threading.Event) -> None:
    """Real time: wait for the next step, then take the commands that arrived meanwhile."""
    with world.cond:
        while not stop.is_set():
            world.check()
            left = until - time.monotonic()
            if left <= 0.0:
                break
            world.cond.wait(min(left, 0.1))
    world.poll()


def _lockstep_wait(world: WorldBus, resend: Callable[[], None],
                   stats: dict[str, int], stop: threading.Event) -> dict[int, schema.CmdMsg]:
    """Wait until every live agent answered ``world.want_k`` (bounded; re-sends on the way)."""
    c = world.config
    start = time.monotonic()
    deadline, next_resend = start + c.deadline_s, start + c.resend_s
    with world.cond:
        while not stop.is_set():
            world.check()
            if not world.pending():
                break
            now = time.monotonic()
            if now >= deadline:
                stats["deadline_misses"] += 1
                break
            if now >= next_resend:
                stats["resends"] += 1
                resend()
                next_resend = now + c.resend_s
            world.cond.wait(min(deadline, next_resend, now + 0.5) - now)
        got, world.want_k, world.got = world.got, None, {}
    return got


def _make_team(c: WorldConfig, session: zenoh.Session) -> BackendTeam:
    """Build the robots' backends; ``ros2`` groups share the world's Zenoh session."""
    assignment = parse_backends(c.backends, c.robots)
    factory = None
    if "ros2" in assignment.kinds:
        from .ros2 import ros2_factory  # zenoh-dependent, imported only when used

        factory = ros2_factory(session, cmd_timeout_s=c.cmd_timeout_s)
    return BackendTeam(assignment, robot=c.robot, seed=c.seed, ros2_factory=factory)


def run_world(config: WorldConfig, *, stop: threading.Event | None = None,
              progress: Callable[[int, int], None] | None = None,
              on_sample: Callable[[TeamLog, int], None] | None = None) -> WorldResult | None:
    """Run the world until the end of the scenario (or until ``stop`` is set).

    Parameters
    ----------
    config : WorldConfig
        Checked settings.
    stop : threading.Event, optional
        Set to abort; the run then returns None and nothing is recorded.
    progress : callable, optional
        Called as ``progress(step, total)``.
    on_sample : callable, optional
        Called as ``on_sample(log, k)`` once sample ``k`` is recorded (streaming logs).

    Returns
    -------
    WorldResult or None
        The log and runtime statistics; None if stopped early.

    Raises
    ------
    TimeoutError
        If the shape or some agent is not there within ``config.wait_agents_s``.
    """
    stop = stop or threading.Event()
    c = config
    n, K = c.robots, round(c.duration / c.dt)
    T = K + 1
    q0 = initial_poses(c.scenario, n, seed=c.seed, robot=c.robot)
    phi = slot_angles(n)
    log = _empty_log(T, n, c.dt)
    stats = {"deadline_misses": 0, "missing_commands": 0, "resends": 0, "late_commands": 0,
             "ring_full": 0,
             "stale_commands": 0, "estop_ticks": 0, "dead_robot_ticks": 0}
    paused_s = 0.0
    phi_seq = 0  # roster seq that ``phi`` was derived from
    tick_s: list[float] = []
    jitter_s: list[float] = []
    with open_client(c.connect, lease_ms=c.lease_ms) as session:
        world = WorldBus(c, session)
        team = _make_team(c, session)
        team.reset(q0)
        if not team.all_ideal:
            log.q_reported, log.wheels_applied = np.empty((T, n, 3)), np.empty((T, n, 2))
        token = session.liveliness().declare_token(keys.alive_key(c.team, "world", 0))
        try:
            world.wait_ready(stop)
            team.wait_ready(c.wait_agents_s, stop)
            team.reset(q0)
            latest = world.latest
            wall0 = time.monotonic()
            next_step = wall0
            for k in range(T):
                if stop.is_set():
                    team.stop()
                    return None
                t = k * c.dt
                if c.mode == "lockstep" and (world.link_down or not world.roster.live):
                    # nobody can answer (router lost, or every agent gone): hold the clock
                    paused = time.monotonic()
                    world.hold_clock(k, t, wall0, stop)
                    paused_s += time.monotonic() - paused
                world.update_roster(k, t, wall0)
                if world.roster_seq != phi_seq:  # the live set changed: the slots may move
                    phi, phi_seq = world.roster.phis(), world.roster_seq
                if c.mode == "realtime":
                    _sleep_until(world, next_step, stop)
                    jitter_s.append(time.monotonic() - next_step)
                    next_step += c.dt
                q, q_rep, wheels = team.true_pose(), team.pose(), team.wheels()
                t0 = time.monotonic()
                D = pairwise_distances(q[:, :2])
                obstacle, _ = closest_robot(q[:, :2], sensor_range=c.sensor_range, distances=D)
                obstacle = sensed_in_belief(obstacle, q, q_rep)
                obstacle = team.sensed(obstacle)
                if c.mode == "lockstep":
                    with world.cond:  # before the states go out: answers may come at once
                        world.want_k, world.got = k, {}
                world.publish(k, t, q_rep, wheels, phi, obstacle)
                world.tick(k, t)
                assert world.schedule is not None
                cmd_arr = np.zeros((n, 2))
                diags: list[schema.CmdDiag | None] = [None] * n
                if c.mode == "lockstep":
                    got = _lockstep_wait(
                        world, functools.partial(world.publish, k, t, q_rep, wheels, phi,
                                                 obstacle),
                        stats, stop)
                    stats["missing_commands"] += n - len(got)
                    for i, cmd in got.items():
                        cmd_arr[i], diags[i] = cmd.wheels, cmd.diag
                else:
                    now = time.monotonic()
                    live = set(world.roster.live)
                    with world.cond:
                        for i in range(n):
                            held = latest.get(i)
                            if i not in live:  # its token is gone: stop it at once
                                latest.pop(i, None)
                                stats["dead_robot_ticks"] += 1
                                continue
                            if held is None or now - held[1] > c.cmd_timeout_s:
                                stats["stale_commands" if held else "missing_commands"] += 1
                                continue
                            cmd_arr[i], diags[i] = held[0].wheels, held[0].diag
                q_d_world = None
                if any(g is None for g in diags):  # the slots stand in for missing diagnostics
                    st = slots(shape_state(world.schedule, t), phi,
                               scale_floor=c.params.scale_floor)
                    q_d_world = np.concatenate([st.pos, st.theta[:, None]], axis=1)
                if world.estop:  # second line of defence: zero every wheel here too
                    cmd_arr[:] = 0.0
                    stats["estop_ticks"] += 1
                tick_s.append(time.monotonic() - t0)
                _record(log, k, q, cmd_arr, diags, q_d_world, 2.0 * c.robot.radius, D)
                if on_sample is not None:
                    on_sample(log, k)
                if k < K:
                    team.apply(cmd_arr, dt=c.dt)
                if log.q_reported is not None and log.wheels_applied is not None:
                    log.q_reported[k], log.wheels_applied[k] = q_rep, team.applied()
                if progress is not None:
                    progress(k + 1, T)
            wall = time.monotonic() - wall0
            world.tick(K, K * c.dt, final=True)
            with world.cond:
                stats["late_commands"] = world.late_commands
            stats["ring_full"] = world.ring_full
        finally:
            team.stop()
            team.close()
            token.undeclare()
            world.alive.close()
            if world.injector is not None:
                world.injector.close()
    out: dict[str, Any] = {
        "transport": "zenoh", "mode": c.mode, "team": c.team, "steps": T,
        "wall_time_s": wall, "real_time_factor": (K * c.dt) / wall if wall > 0 else None,
        **stats,
        "tick_ms": _ms_stats(tick_s),
        "world_drops": dict(world.drops.counts),
        "world_drops_by_source": dict(sorted(world.drops_by_source.items())),
        "world_overflow_by_source": dict(sorted(world.overflow_by_source.items())),
        "conflicting_publishers": world.conflict_report(),
        "agent_drops": {str(i): v for i, v in sorted(world.agent_drops.items())},
        "agent_health": {str(i): v for i, v in sorted(world.agent_health.items())},
        "backend_health": team.health(),
        "paused_s": paused_s,
        "roster_policy": c.roster_policy,
        "roster_events": world.roster_events,
        "router_gaps": world.link_gaps + ([{"t_s": world.link_down["t_s"], "until_t_s": None,
                                            "wall_s": None}] if world.link_down else []),
    }
    if jitter_s:
        out["jitter_ms"] = _ms_stats(jitter_s)
    return WorldResult(log, out)
