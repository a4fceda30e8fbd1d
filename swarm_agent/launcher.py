"""``swarm run``'s engine: a whole distributed team as separate OS processes.

The launcher opens an embedded Zenoh router on a free loopback port, starts the shape
server and one agent per robot, waits for their liveliness tokens, then starts the
world-sim, which writes the run directory. Every child is a fresh interpreter started with
``subprocess`` in its own session (never a fork of this process, which holds a live
session) and watches this process's pid, so that it exits if the launcher dies. The end of
the run, Ctrl-C, SIGTERM or the crash of any child tears the whole group down.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from world_sim.rundir import read_summary

from .bus import keys, schema
from .bus.faults import parse_faults
from .bus.security import ENV_CA, ENV_CERT, ENV_KEY, TlsFiles, tls_env
from .bus.session import LivelinessWatch, Router, embedded_router, use_lean_runtime
from .config_io import params_to_dict
from .core import ControllerParams, RobotParams, Scenario
from .core.limits import check_team_size
from .core.roster import ROSTER_POLICIES
from .endpoint import ENDPOINT_NAME, Endpoint, write_endpoint
from .procgroup import ProcessGroup, interrupts_end_the_run

__all__ = ["ChildFailedError", "ProcessGroup", "RunConfig", "launch"]

_log = logging.getLogger("swarm_agent.launcher")


class ChildFailedError(RuntimeError):
    """A child process exited early or the team did not come up in time."""


@dataclass(frozen=True)
class RunConfig:
    """Settings of a distributed run.

    Attributes
    ----------
    scenario : Scenario
        The preset.
    robots : int
        Team size (one agent process each).
    mode : str
        ``"lockstep"`` or ``"realtime"``.
    duration, dt : float
        Length of the run and the world's step, s.
    seed : int
        Seed of random starts.
    params, robot : ControllerParams, RobotParams
        Controller and robot settings (sent to every process in a config file).
    out : Path
        Run directory.
    figures : bool
        Draw figures and the GIF.
    rulebase : Path or None
        TS rule base file for the agents (None: the shipped one).
    team : str
        Key namespace.
    agent_rate_hz : float
        Agents' loop rate in real-time mode, Hz; the world-sim publishes the states at this
        rate too (``WorldConfig.state_rate_hz``).
    startup_timeout_s : float
        Bound on the wait for every process's liveliness token, s.
    backends : tuple of str
        ``--backend`` specs handed to the world-sim (:mod:`world_sim.backends`).
    router_host : str
        Address the embedded router listens on (``0.0.0.0`` lets real robots on the
        network connect; the team's own processes still use loopback).
    router_port : int or None
        Its TCP port; a free one by default. Give one when ROS 2 robots must connect.
    operator_host, operator_port : str, int or None
        Secure profile: the listener of the operator's router, a router process apart from
        the public one (``swarm stop``, the console and the team's own processes connect
        there, out of reach of a handshake flood or a full session table on the public
        port; docs/security.md); loopback and a free port by default.
    console_port : int or None
        Also serve the operator console (``swarm console``) for this run on this port,
        on loopback.
    foxglove_port : int or None
        Also serve the run live to Foxglove (``swarm foxglove``) on this port, on loopback.
    foxglove_robot_channels : int or None
        ``swarm foxglove --robot-channels``: per-robot channels of robots below this id
        only (None: every robot).
    foxglove_token : str or None
        The Foxglove server's secret token (in its environment, as the console's).
    console_token : str or None
        The console's secret token (handed over in its environment, not its arguments);
        None lets the console draw one, which then nobody but its log knows.
    secure : bool
        Run the whole team under the secure profile (mutual TLS, access control by
        certificate name; :mod:`swarm_agent.bus.security`).
    cert_dir : Path or None
        Certificates of the secure profile (``swarm deploy certs``); None creates a
        throw-away CA and set in a private temporary directory, removed at the end (never
        in ``out``).
    keep_going : bool
        Keep the run going when an agent process exits (the world-sim stops that robot and
        the ring re-links, docs/reliability.md); without it any child's exit aborts the run.
    roster_policy : str
        Slots once agents are missing: ``"respace"`` or ``"hold"``.
    faults : str or None
        Fault injection spec (:mod:`swarm_agent.bus.faults`) for every agent and, on
        ``cmd``, the world-sim.
    agent_nice : int
        Niceness the agent processes add to their own (0-19): with many agents on few
        cores, the router and the world-sim, which every robot waits for, keep their pace.
    """

    scenario: Scenario
    robots: int
    out: Path
    mode: str = "lockstep"
    duration: float = 300.0
    dt: float = 0.05
    seed: int = 0
    params: ControllerParams = field(default_factory=ControllerParams)
    robot: RobotParams = field(default_factory=RobotParams)
    figures: bool = True
    rulebase: Path | None = None
    team: str = keys.DEFAULT_TEAM
    agent_rate_hz: float = 10.0
    startup_timeout_s: float = 120.0
    backends: tuple[str, ...] = ()
    router_host: str = "127.0.0.1"
    router_port: int | None = None
    operator_port: int | None = None
    operator_host: str = "127.0.0.1"
    console_port: int | None = None
    console_token: str | None = field(default=None, repr=False)
    foxglove_port: int | None = None
    foxglove_robot_channels: int | None = None
    foxglove_token: str | None = field(default=None, repr=False)
    secure: bool = False
    cert_dir: Path | None = None
    keep_going: bool = False
    roster_policy: str = "respace"
    faults: str | None = None
    agent_nice: int = 0

    def __post_init__(self) -> None:
        keys.validate_team(self.team)
        if not (isinstance(self.agent_nice, int) and 0 <= self.agent_nice <= 19):
            raise ValueError(f"--agent-nice must be an integer in [0, 19], got {self.agent_nice!r}")
        if self.mode not in schema.MODES:
            raise ValueError(f"RunConfig.mode must be one of {schema.MODES}, got {self.mode!r}")
        check_team_size(self.robots)
        if not (math.isfinite(self.agent_rate_hz) and 0.1 <= self.agent_rate_hz <= 1000.0):
            raise ValueError(f"--agent-rate must be in [0.1, 1000] Hz, got {self.agent_rate_hz}")
        if self.roster_policy not in ROSTER_POLICIES:
            raise ValueError(f"--roster-policy must be one of {', '.join(ROSTER_POLICIES)}, "
                             f"got {self.roster_policy!r}")
        if self.faults is not None:
            parse_faults(self.faults)
        if not 0.0 < self.startup_timeout_s <= 3600.0:
            raise ValueError("RunConfig.startup_timeout_s must be in (0, 3600]")
        for name in ("router_port", "operator_port", "console_port", "foxglove_port"):
            port = getattr(self, name)
            if port is not None and not 1 <= port <= 65535:
                raise ValueError(f"--{name.replace('_', '-')} must be in [1, 65535], got {port}")


def _module(name: str, *args: str) -> list[str]:
    return [sys.executable, "-m", name, *args]


@contextlib.contextmanager
def _lean_router(*, host: str, port: int | None) -> Iterator[Router]:
    """The open profile's embedded router on zenoh's lean runtime (one worker thread).

    Routing a lockstep tick hands each message from an ``rx`` thread to a ``tx`` thread in
    zenoh's default runtime (about 35 wake-ups a tick at 21 robots); on one worker it takes
    about 8 and 0.8 of the CPU (docs/benchmarks.md). ``ZENOH_RUNTIME`` is set only while
    the router opens (zenoh reads it once per process, at its first session), so the
    children do not inherit it. No Python runs in that worker: the launcher's subscribers
    are a ring (the ticks) and an indirect callback (liveliness).
    """
    had = os.environ.get("ZENOH_RUNTIME")
    use_lean_runtime()
    try:
        cm = embedded_router(host=host, port=port)
        router = cm.__enter__()
    finally:
        if had is None:
            os.environ.pop("ZENOH_RUNTIME", None)
    with contextlib.ExitStack() as stack:
        stack.push(cm)
        yield router


class _TickProgress:
    """``progress(step, total)`` from the team clock, read ``1 / period_s`` times a second.

    The newest tick waits in a zenoh ring of one (no Python runs per tick in the router's
    process); a thread of its own takes it every ``period_s`` and once more at :meth:`close`.
    """

    def __init__(self, session: zenoh.Session, team: str, total: int,
                 progress: Callable[[int, int], None], *, period_s: float = 0.1) -> None:
        self.total, self.progress, self.period_s = total, progress, period_s
        self.ring = session.declare_subscriber(keys.tick_key(team), zenoh.handlers.RingChannel(1))
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, name="tick-progress", daemon=True)
        self.thread.start()

    def _poll(self) -> None:
        sample = self.ring.try_recv()
        if sample is None:
            return
        try:
            tick = schema.decode_tick(sample.payload.to_bytes())
        except schema.SchemaError:
            return  # a monitor only: the world-sim counts what matters
        self.progress(min(tick.k + 1, self.total), self.total)

    def _run(self) -> None:
        while not self.done.wait(self.period_s):
            self._poll()
        self._poll()

    def close(self) -> None:
        """Stop following (after a last look at the newest tick) and undeclare the ring."""
        self.done.set()
        self.thread.join()
        self.ring.undeclare()


def launch(config: RunConfig, *, progress: Callable[[int, int], None] | None = None,
           log_dir: Path | None = None,
           on_ready: Callable[[Endpoint], None] | None = None) -> dict[str, Any]:
    """Run a distributed team and return the summary written to ``config.out``.

    Parameters
    ----------
    config : RunConfig
        Checked settings.
    progress : callable, optional
        Called as ``progress(step, total)`` from the team clock, about ten times a
        second (the newest tick; :class:`_TickProgress`).
    log_dir : Path, optional
        Keep the children's logs here (default: a temporary directory, removed).
    on_ready : callable, optional
        Called with the team's :class:`~swarm_agent.endpoint.Endpoint` once the router is
        up, before any child starts. The same record goes to ``endpoint.json`` in the run
        directory once every agent and the shape server are up (so the file's presence
        means the team answers: the companion commands' ``--run DIR`` wait for it).

    Returns
    -------
    dict
        Content of ``summary.json``.

    Raises
    ------
    ChildFailedError
        If a child exits early or the team does not come up in time; the message holds the
        tail of the failing child's output.
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, after the teardown.
    """
    c = config
    with tempfile.TemporaryDirectory(prefix="swarm-run-") as tmp:
        logs = Path(log_dir) if log_dir is not None else Path(tmp)
        logs.mkdir(parents=True, exist_ok=True)
        (Path(c.out) / ENDPOINT_NAME).unlink(missing_ok=True)  # a stale one of an earlier run
        _private(logs)
        env_for, router_cm = _profile(c, Path(tmp), logs)
        with interrupts_end_the_run(), router_cm as router:
            connect = router.endpoint
            if router.local_endpoint is not None:
                # secure: the team's own processes and the console use the operator's router,
                # a process apart from the public one (its own session table and listener)
                connect = _loopback(router.local_endpoint)
                _log.info("operator's router %s, public %s", connect, router.endpoint)
            elif c.router_host in ("0.0.0.0", "[::]"):  # listening everywhere: use loopback
                connect = _loopback(router.endpoint)
            where = Endpoint(
                connect=connect, router=router.endpoint, team=c.team, run_dir=str(c.out),
                console=(f"http://127.0.0.1:{c.console_port}/" if c.console_port is not None
                         else None),
                foxglove=(f"ws://127.0.0.1:{c.foxglove_port}" if c.foxglove_port is not None
                          else None),
                cert_dir=str(_cert_dir(c, Path(tmp))) if c.secure else None, pid=os.getpid())
            if on_ready is not None:
                on_ready(where)
            cfg_file = Path(tmp) / "team.json"
            cfg_file.write_text(json.dumps({
                "team": c.team, "connect": connect, **params_to_dict(c.params, c.robot),
            }))
            common = ["--config", str(cfg_file), "--parent-pid", str(os.getpid())]
            total = round(c.duration / c.dt) + 1

            follow = (_TickProgress(router.session, c.team, total, progress)
                      if progress is not None else None)
            watch = LivelinessWatch(router.session, keys.alive_wildcard(c.team))
            token = router.session.liveliness().declare_token(
                keys.alive_key(c.team, "launcher", os.getpid()))
            try:
                with ProcessGroup(logs) as group:
                    from .deploy.certs import common_name

                    if c.console_port is not None:
                        group.start("console", _module(
                            "swarm_agent.cli.console_cmd", "--connect", connect,
                            "--team", c.team, "--port", str(c.console_port),
                            "--scenario", c.scenario.name,
                            *(("--robots", str(c.robots)) if c.robots <= 200 else ()),
                            "--parent-pid", str(os.getpid())),
                            {**(env_for(common_name("operator", c.team)) or {}),
                             **({} if c.console_token is None
                                else {"SWARM_CONSOLE_TOKEN": c.console_token})})
                    if c.foxglove_port is not None:
                        group.start("foxglove", _module(
                            "swarm_agent.cli.foxglove_cmd", "--connect", connect,
                            "--team", c.team, "--port", str(c.foxglove_port),
                            "--robots", str(c.robots), "--parent-pid", str(os.getpid()),
                            *(() if c.foxglove_robot_channels is None else
                              ("--robot-channels", str(c.foxglove_robot_channels)))),
                            {**(env_for(common_name("operator", c.team)) or {}),
                             **({} if c.foxglove_token is None
                                else {"SWARM_FOXGLOVE_TOKEN": c.foxglove_token})})
                    _run(c, group, watch, common, env_for,
                         team_up=lambda: write_endpoint(c.out, where),
                         router_failed=router.failed or (lambda: None))
            finally:
                token.undeclare()
                watch.close()
                if follow is not None:
                    follow.close()

        return read_summary(c.out)


#: Children of an open run ignore any SWARM_TLS_* of the launcher's environment.
_NO_TLS = {ENV_CA: "", ENV_CERT: "", ENV_KEY: ""}


def _cert_dir(c: RunConfig, tmp: Path) -> Path:
    """Certificates of a secure run: ``--cert-dir``, or throw-away ones in the launcher's ``tmp``."""
    return tmp / "certs" if c.cert_dir is None else Path(c.cert_dir)


def _loopback(endpoint: str) -> str:
    """``endpoint`` as a process on this host dials it (a wildcard address becomes loopback)."""
    proto, rest = endpoint.split("/", 1)
    host, port = rest.rsplit(":", 1)
    return f"{proto}/127.0.0.1:{port}" if host in ("0.0.0.0", "[::]", "::") else endpoint


def _private(logs: Path) -> None:
    """Make the log folder private (0700): its files are the operator's (docs/security.md)."""
    with contextlib.suppress(OSError):  # not ours to change: the files are 0600 anyway
        if logs.stat().st_uid == os.getuid():
            logs.chmod(0o700)


def _profile(c: RunConfig, tmp: Path, logs: Path) -> tuple[
        Callable[[str], dict[str, str] | None], contextlib.AbstractContextManager[Router]]:
    """The router to run and each child's extra environment: open, or the secure profile.

    Without ``cert_dir`` a throw-away CA and team are made in ``tmp`` (the launcher's
    private temporary directory, mode 700, removed at the end of the run): the CA key never
    lands in the run directory, which is meant to be shared. ``endpoint.json`` names that
    folder while the run lasts, so that companion commands (``--run DIR``) can use the
    operator's certificate.
    """
    if not c.secure:
        return (lambda cn: _NO_TLS), _lean_router(host=c.router_host, port=c.router_port)
    from .deploy.certs import common_name, make_team_certs

    cert_dir = _cert_dir(c, tmp)
    if c.cert_dir is None:
        make_team_certs(cert_dir, team=c.team, robots=c.robots)
    TlsFiles.in_dir(cert_dir, common_name("router", c.team)).check()

    def env_for(cn: str) -> dict[str, str]:
        return tls_env(TlsFiles.in_dir(cert_dir, cn).check())

    for cn in ("world-sim", "shape-server"):
        env_for(common_name(cn, c.team))
    for i in range(c.robots):  # fail before anything starts if a certificate is missing
        env_for(common_name("robot", c.team, i))
    from .deploy.router import secure_router_pair

    return env_for, secure_router_pair(cert_dir, team=c.team, robots=c.robots, log_dir=logs,
                                       host=c.router_host, port=c.router_port,
                                       operator_host=c.operator_host,
                                       operator_port=c.operator_port)


def _run(c: RunConfig, group: ProcessGroup, watch: LivelinessWatch, common: list[str],
         env_for: Callable[[str], dict[str, str] | None],
         team_up: Callable[[], object] = lambda: None,
         router_failed: Callable[[], str | None] = lambda: None) -> None:
    """Start the team, wait for it, call ``team_up``, run the world-sim to its end.

    ``router_failed`` (the secure profile's public router, a process of its own) ends the
    run with its reason, as the crash of any child does.
    """
    from .deploy.certs import common_name

    group.start("shape-server", _module("shape_server.cli", "--scenario", c.scenario.name,
                                        *common), env_for(common_name("shape-server", c.team)))
    agent_args = ["--robots", str(c.robots), "--mode", c.mode, "--rate", str(c.agent_rate_hz)]
    if c.agent_nice:
        agent_args += ["--nice", str(c.agent_nice)]
    if c.rulebase is not None:
        agent_args += ["--rulebase", str(c.rulebase)]
    if c.faults is not None:
        agent_args += ["--faults", c.faults]
    for i in range(c.robots):
        group.start(f"agent-{i:02d}", _module("swarm_agent.cli.agent_cmd", "--id", str(i),
                                              *agent_args, *common),
                    env_for(common_name("robot", c.team, i)))

    def crashed() -> str | None:
        gone = group.exited()
        if not gone:
            return router_failed()
        name, code = next(iter(gone.items()))
        return f"{name} exited with code {code} during start-up:\n{group.tail(name)}"

    want = [keys.alive_key(c.team, "shape", 0)]
    want += [keys.alive_key(c.team, "agent", i) for i in range(c.robots)]
    try:
        watch.wait_for(want, timeout=c.startup_timeout_s, abort=crashed)
    except (TimeoutError, RuntimeError) as exc:
        raise ChildFailedError(str(exc)) from None
    team_up()
    world = ["--scenario", c.scenario.name, "--robots", str(c.robots), "--mode", c.mode,
             "--dt", repr(c.dt), "--duration", repr(c.duration), "--seed", str(c.seed),
             "--out", str(c.out), "--wait-s", "30", "--force"]  # `swarm run` checked --out
    # real time: the states at the agents' loop rate (a state between two cycles is unread)
    world += ["--roster-policy", c.roster_policy, "--state-rate", repr(c.agent_rate_hz)]
    if c.faults is not None:
        world += ["--faults", c.faults]
    if not c.figures:
        world.append("--no-figures")
    for spec in c.backends:
        world += ["--backend", spec]
    proc = group.start("world-sim", _module("world_sim.cli", *world, *common),
                       env_for(common_name("world-sim", c.team)))
    lost: set[str] = set()
    while True:
        try:
            code = proc.wait(timeout=0.2)
        except subprocess.TimeoutExpired:
            code = None
        why = router_failed()
        if why is not None:
            raise ChildFailedError(f"{why} (during the run)")
        gone = {n: r for n, r in group.exited().items() if n != "world-sim"}
        if c.keep_going:
            for name in sorted(n for n in gone if n.startswith("agent-") and n not in lost):
                lost.add(name)
                _log.warning("%s exited with code %s; the run goes on without it",
                             name, gone[name])
            gone = {n: r for n, r in gone.items() if not n.startswith("agent-")}
        if gone:
            name, rc = next(iter(gone.items()))
            raise ChildFailedError(f"{name} exited with code {rc} during the run:\n"
                                   f"{group.tail(name)}")
        if code is not None:
            if code != 0:
                raise ChildFailedError(f"world-sim exited with code {code}:\n"
                                       f"{group.tail('world-sim')}")
            return
