"""Shared helpers of the fault tests: a team of real processes with recorders on the router.

Every wait is bounded and on a message, a token or a process exit; every process is torn
down by the owning fixture, also when the test fails.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
from prockit import wait_until

from swarm_agent.bus import keys, membership, schema
from swarm_agent.config_io import params_to_dict
from swarm_agent.core import ControllerParams, RobotParams
from swarm_agent.procgroup import ProcessGroup
from world_sim.rundir import read_run_dir

STARTUP_S = 120.0  # bound on a team's start-up on a loaded 2-core machine
PY = [sys.executable, "-m"]


class Ticks:
    """The ticks ``k`` of a team's clock as they arrive, on a monitor's session.

    ``last`` is the latest (-1 before the first); :meth:`wait` waits for a tick, bounded.
    Use as a context manager, or :meth:`close` it.
    """

    def __init__(self, session, team):
        self.k: list[int] = []
        self._sub = session.declare_subscriber(keys.tick_key(team), self._on)

    def _on(self, sample):
        with contextlib.suppress(schema.SchemaError):  # a monitor: the world-sim counts drops
            self.k.append(schema.decode_tick(sample.payload.to_bytes()).k)

    @property
    def last(self):
        return self.k[-1] if self.k else -1

    def wait(self, k, *, timeout):
        """Wait until tick ``k`` (or a later one) has arrived; return the latest."""
        wait_until(lambda: self.last >= k, timeout=timeout, what=f"tick {k}")
        return self.last

    def close(self):
        self._sub.undeclare()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Recorder:
    """Subscribes (as a monitor, on the router's own session) to a team's traffic."""

    def __init__(self, session, team):
        self.lock = threading.Lock()
        self.ticks: list[tuple[float, schema.TickMsg]] = []
        self.rosters: list[tuple[float, membership.RosterMsg]] = []
        self.health: dict[int, list[tuple[float, dict]]] = {}
        self.cmds: list[tuple[float, schema.CmdMsg]] = []
        self.bad_cmds = 0
        self.subs = [
            session.declare_subscriber(keys.tick_key(team), self._tick),
            session.declare_subscriber(membership.roster_key(team), self._roster),
            session.declare_subscriber(keys.robot_wildcard(team, "diag"), self._diag),
            session.declare_subscriber(keys.robot_wildcard(team, "cmd"), self._cmd),
        ]

    def _tick(self, s):
        try:
            m = schema.decode_tick(s.payload.to_bytes())
        except schema.SchemaError:
            return
        with self.lock:
            self.ticks.append((time.monotonic(), m))

    def _roster(self, s):
        try:
            m = membership.decode_roster(s.payload.to_bytes())
        except schema.SchemaError:
            return
        with self.lock:
            self.rosters.append((time.monotonic(), m))

    def _diag(self, s):
        try:
            h = schema.decode_health(s.payload.to_bytes())
        except schema.SchemaError:
            return
        with self.lock:
            self.health.setdefault(h.id, []).append((time.monotonic(), h.counters))

    def _cmd(self, s):
        try:
            c = schema.decode_cmd(s.payload.to_bytes())
        except schema.SchemaError:
            with self.lock:
                self.bad_cmds += 1
            return
        with self.lock:
            self.cmds.append((time.monotonic(), c))

    def team_time(self):
        with self.lock:
            return self.ticks[-1][1].t if self.ticks else -1.0

    def live_at(self, since):
        """Live set of the first roster received after ``since`` that differs from the one before."""
        with self.lock:
            return [(t, m.roster.live) for t, m in self.rosters if t >= since]

    def last_counters(self, rid, since=-math.inf):
        with self.lock:
            got = [c for t, c in self.health.get(rid, []) if t >= since]
        return got[-1] if got else None

    def close(self):
        for s in self.subs:
            s.undeclare()


class Team:
    """A shape server, agents and a world-sim of one team, as real processes.

    ``mode`` is the team's clock: ``"lockstep"`` or ``"realtime"``.
    """

    def __init__(self, endpoint, tmp_path, *, team, scenario, robots, mode, gains="fixed",
                 agent_args=(), lease_ms=None, certs=None):
        self.endpoint, self.team, self.scenario, self.robots = endpoint, team, scenario, robots
        self.certs = certs  # the secure profile: each process gets its own certificate
        self.mode = mode
        self.dir = tmp_path / team
        self.dir.mkdir()
        cfg = self.dir / "team.json"
        body = {"team": team, "connect": endpoint, **params_to_dict(ControllerParams(gains=gains),
                                                                     RobotParams())}
        if lease_ms is not None:
            body["lease_ms"] = lease_ms
        cfg.write_text(json.dumps(body))
        self.common = ["--config", str(cfg)]
        self.agent_args = list(agent_args)
        self.group = ProcessGroup(self.dir)
        self.restarts = 0

    def tls(self, cn):
        """The environment that gives a process certificate ``cn.team`` (None: open profile)."""
        if self.certs is None:
            return None
        from swarm_agent.bus.security import TlsFiles, tls_env

        return tls_env(TlsFiles.in_dir(self.certs, f"{cn}.{self.team}"))

    def start_shape(self):
        return self.group.start("shape", [*PY, "shape_server.cli", "--scenario", self.scenario,
                                          *self.common], self.tls("shape-server"))

    def start_agent(self, i, name=None):
        return self.group.start(name or f"agent-{i}", [
            *PY, "swarm_agent.cli.agent_cmd", "--id", str(i), "--robots", str(self.robots),
            "--mode", self.mode, *self.agent_args, *self.common], self.tls(f"robot-{i}"))

    def start(self, watch):
        self.start_shape()
        for i in range(self.robots):
            self.start_agent(i)
        want = [keys.alive_key(self.team, "shape", 0)]
        want += [keys.alive_key(self.team, "agent", i) for i in range(self.robots)]
        watch.wait_for(want, timeout=STARTUP_S, abort=self._crashed)

    def _crashed(self):
        gone = self.group.exited()
        return f"children exited during start-up: {gone}" if gone else None

    def start_world(self, out, *, duration, dt=0.1, extra=()):
        argv = [*PY, "world_sim.cli", "--scenario", self.scenario, "--robots", str(self.robots),
                "--mode", self.mode, "--duration", repr(duration), "--dt", repr(dt),
                "--out", str(out), "--no-figures", *extra, *self.common]
        return self.group.start("world", argv, self.tls("world-sim"))

    def finish_world(self, proc, out, *, timeout):
        code = proc.wait(timeout=timeout)
        assert code == 0, self.group.tail("world", 40)
        return read_run_dir(out)


def position_errors(logs, ids=None):
    """Array (T, len(ids)) of |p - p_d| from the robots' CSV logs, m."""
    ids = range(len(logs)) if ids is None else ids
    return np.stack([np.hypot(logs[i]["x"] - logs[i]["x_d"], logs[i]["y"] - logs[i]["y_d"])
                     for i in ids], axis=1)


def write_figures(path: Path, figures: dict):
    """Append measured figures of a fault test to a JSON-lines file (for docs/reliability.md)."""
    with path.open("a", encoding="utf-8") as fh:
        fh.write(json.dumps(figures) + "\n")
