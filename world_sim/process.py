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
older than ``cmd_timeout_s``; it publishes each robot's state at the agents' rate
(``state_rate_hz``), on the step just before that robot's agent cycle
(:class:`~world_sim.state_phase.StatePhases`).

Threads: in lockstep every received message is validated and stored in zenoh's receiving
thread, under the world's condition variable
(:func:`~swarm_agent.bus.session.direct_callback`), and the main thread sleeps until the
last live agent's command for the tick arrives (one wake-up per tick, not one per command).
In real time the commands and health reports wait in zenoh ring channels and each step takes
them in one batch. The live agents are tracked from liveliness changes, not re-parsed per
message. That bus side (subscriptions, publishers, liveliness, roster) is
:class:`world_sim.world_bus.WorldBus`; the world side of a step (sensing, the log, the
backends) is :class:`world_sim.step.WorldStep`, the same as the in-process engine's. This
module is the loop between the two; the settings are :class:`world_sim.config.WorldConfig`.
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import open_client
from swarm_agent.core import Diagnostics, shape_state, slot_angles, slots

from .backends import BackendTeam, parse_backends
from .config import WorldConfig
from .ros2 import ros2_factory
from .state_phase import StatePhases
from .step import WorldStep, initial_poses
from .teamlog import TeamLog, empty_log
from .world_bus import WorldBus

__all__ = ["WorldResult", "run_world"]


@dataclass
class WorldResult:
    """A finished run: the log and the runtime statistics (JSON-ready)."""

    log: TeamLog
    stats: dict[str, Any]


def _ms_stats(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}


def diag_columns(diags: list[schema.CmdDiag | None], q_d_world: np.ndarray | None
                 ) -> Diagnostics:
    """The agents' diagnostics of one tick as the team's columns (NaN where none came).

    Parameters
    ----------
    diags : list of CmdDiag or None
        Robot ``i``'s diagnostics, None where it sent none (or no command).
    q_d_world : ndarray of shape (n, 3) or None
        The slots, which stand in for ``q_d`` where a robot sent no diagnostics; needed,
        and given, only then.

    Returns
    -------
    Diagnostics
        As :func:`swarm_agent.core.control_step` returns for the team; flags are False
        where a robot sent nothing.
    """
    n = len(diags)
    rows = [i for i, g in enumerate(diags) if g is not None]
    got = [g for g in diags if g is not None]

    def col(name: str, width: int) -> np.ndarray:
        out = np.full((n, width), np.nan) if width else np.full(n, np.nan)
        if got:
            out[rows] = [getattr(g, name) for g in got]
        return out

    def flag(name: str) -> np.ndarray:
        out = np.zeros(n, bool)
        if got:
            out[rows] = [getattr(g, name) for g in got]
        return out

    q_d = col("q_d", 3)
    if len(rows) < n:
        assert q_d_world is not None
        missing = np.setdiff1d(np.arange(n), rows)
        q_d[missing] = q_d_world[missing]
    return Diagnostics(q_d=q_d, sigma2_err=col("sigma2_err", 3), sigma3_err=col("sigma3_err", 3),
                       lam2=col("lam2", 3), lam3=col("lam3", 3), contrib=col("contrib", 3),
                       task1_active=flag("task1_active"), saturated=flag("saturated"),
                       invalid=flag("invalid"), raw_peak=col("raw_peak", 0),
                       gain_bounded=flag("gain_bounded"))


def _make_team(c: WorldConfig, session: zenoh.Session) -> BackendTeam:
    """Build the robots' backends; ``ros2`` groups share the world's Zenoh session."""
    assignment = parse_backends(c.backends, c.robots)
    factory = None
    if "ros2" in assignment.kinds:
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
    stats = {"deadline_misses": 0, "missing_commands": 0, "resends": 0, "late_commands": 0,
             "ring_full": 0,
             "stale_commands": 0, "estop_ticks": 0, "dead_robot_ticks": 0}
    paused_s = 0.0
    phases = StatePhases(n, c.state_every)  # real time: states at the agents' rate
    phi_seq = 0  # roster seq that ``phi`` was derived from
    tick_s: list[float] = []
    jitter_s: list[float] = []
    with open_client(c.connect, lease_ms=c.lease_ms) as session:
        world = WorldBus(c, session)
        team = _make_team(c, session)
        team.reset(q0)
        log = empty_log(T, n, c.dt, reported=not team.all_ideal)
        step = WorldStep(team, log, steps=K, dt=c.dt, robot=c.robot, sensor_range=c.sensor_range)
        token = session.liveliness().declare_token(keys.alive_key(c.team, "world", 0))
        try:
            world.wait_ready(stop)
            team.wait_ready(c.wait_agents_s, stop)
            team.reset(q0)
            wall0 = time.monotonic()
            next_step = wall0
            for k in range(T):
                if stop.is_set():
                    team.stop()
                    return None
                t = k * c.dt
                if c.mode == "lockstep" and world.must_hold():
                    # nobody can answer (router lost, or every agent gone): hold the clock
                    paused = time.monotonic()
                    world.hold_clock(k, t, wall0, stop)
                    paused_s += time.monotonic() - paused
                world.update_roster(k, t, wall0)
                if world.roster_seq != phi_seq:  # the live set changed: the slots may move
                    phi, phi_seq = world.roster.phis(), world.roster_seq
                if c.mode == "realtime":
                    world.sleep_until(next_step, stop)
                    jitter_s.append(time.monotonic() - next_step)
                    next_step += c.dt
                t0 = time.monotonic()
                obs = step.sense()
                publish = functools.partial(world.publish, k, t, obs.q_rep, obs.wheels, phi,
                                            obs.obstacle)
                if c.mode == "lockstep":
                    world.expect(k)  # before the states go out: answers may come at once
                if c.mode == "lockstep":
                    publish()
                elif (due := phases.due(k)) is None or due:
                    world.publish(k, t, obs.q_rep, obs.wheels, phi, obs.obstacle, only=due)
                world.tick(k, t)
                assert world.schedule is not None
                if c.mode == "lockstep":
                    got, resends, missed = world.wait_commands(publish, stop)
                    stats["resends"] += resends
                    stats["deadline_misses"] += missed
                    stats["missing_commands"] += n - len(got)
                else:
                    got, counts = world.latest_commands(time.monotonic())
                    phases.observe(k, {i: (cmd.stamp, cmd.k) for i, cmd in got.items()})
                    for name, v in counts.items():
                        stats[name] += v
                cmd_arr = np.zeros((n, 2))
                diags: list[schema.CmdDiag | None] = [None] * n
                for i, cmd in got.items():
                    cmd_arr[i], diags[i] = cmd.wheels, cmd.diag
                q_d_world = None
                if any(g is None for g in diags):  # the slots stand in for missing diagnostics
                    st = slots(shape_state(world.schedule, t), phi,
                               scale_floor=c.params.scale_floor)
                    q_d_world = np.concatenate([st.pos, st.theta[:, None]], axis=1)
                if world.estop:  # second line of defence: zero every wheel here too
                    cmd_arr[:] = 0.0
                    stats["estop_ticks"] += 1
                tick_s.append(time.monotonic() - t0)
                step.record(k, obs, cmd_arr, diag_columns(diags, q_d_world))
                if on_sample is not None:
                    on_sample(log, k)
                step.apply(k, obs, cmd_arr)
                if progress is not None:
                    progress(k + 1, T)
            wall = time.monotonic() - wall0
            world.tick(K, K * c.dt, final=True)
            bus = world.statistics()
        finally:
            team.stop()
            team.close()
            token.undeclare()
            world.close()
    stats["late_commands"], stats["ring_full"] = bus.pop("late_commands"), bus.pop("ring_full")
    stats["state_every"], stats["state_phase_moves"] = phases.every, phases.moves
    out: dict[str, Any] = {
        "transport": "zenoh", "mode": c.mode, "team": c.team, "steps": T,
        "wall_time_s": wall, "real_time_factor": (K * c.dt) / wall if wall > 0 else None,
        **stats,
        "tick_ms": _ms_stats(tick_s),
        "world_drops": bus.pop("world_drops"),
        "world_drops_by_source": bus.pop("world_drops_by_source"),
        "world_overflow_by_source": bus.pop("world_overflow_by_source"),
        "conflicting_publishers": bus.pop("conflicting_publishers"),
        "agent_drops": bus.pop("agent_drops"),
        "agent_health": bus.pop("agent_health"),
        "backend_health": team.health(),
        "paused_s": paused_s,
        "roster_policy": c.roster_policy,
        **bus,
    }
    if jitter_s:
        out["jitter_ms"] = _ms_stats(jitter_s)
    return WorldResult(log, out)
