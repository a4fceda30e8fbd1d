"""An agent's cost at 10 Hz real time, for agents of several installs in one team.

Run ``python -m swarm_agent.bench.agent_cost --python A/bin/python --python B/bin/python``
and read the JSON it prints (docs/benchmarks.md records the figures). One real-time team
of S2 runs on a router of its own: the router, the shape server and the world-sim come from
this interpreter; the agents come from the interpreters given, robot ``i`` from the
``i % len(pythons)``-th, so that every install gets the same messages at the same minutes
(an A/B in one run). For each agent it reads, from ``/proc``:

- the CPU share in steady state: the run time of its threads (``/proc/PID/task/*/schedstat``,
  ns; ``utime + stime`` ticks of ``stat`` where the kernel keeps no schedstats) over a
  window of ``--window`` s that starts ``--warmup`` s after the world's first tick;
- the context switches (``voluntary_ctxt_switches``, ``nonvoluntary_ctxt_switches``) and
  the threads over the same window;
- the peak resident set (``VmHWM``), and whether numpy is mapped into the process
  (``/proc/PID/maps``: an agent runs without it);
- the time from its start (``Popen``) to its first command on the bus, first at the team's
  start (the world then waits for the slowest agent) and then once more per install, for
  an agent restarted into the running team (``restart_first_cmd_s``): the time a robot's
  process takes from its start to driving.

- the input age of each command (its ``stamp`` less the ``stamp`` of the state of the same
  robot and tick it was computed from, both wall clocks of this host): median and 99th
  percentile over the window.

``--state-rate HZ`` sets the world-sim's real-time state rate (``world-sim --state-rate``;
20 publishes every step, as before 2026-12-25); the JSON records it with the 1-minute load
average at the window's end.

``--bare N`` adds ``N`` robots run by bare zenoh sessions
(:mod:`swarm_agent.bench.bare_agent`: the same session, subscriptions to the three state
keys as ring channels, one fixed command put a cycle, nothing decoded or computed), reported
under ``"bare"``: the transport's floor, measured in the same minutes as the agents.

``--controller NAME`` gives every agent that preset (``swarm-agent --controller``) and no
controller settings in its config file, so that trees whose settings differ (an A/B
against an older commit) run one law.

``--python PY@DIR`` runs that install's interpreter on the source tree ``DIR``
(``PYTHONPATH``); every agent runs with ``PYTHONSAFEPATH=1``, so the working directory is
never on its path.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import LivelinessWatch, embedded_router
from swarm_agent.config_io import params_to_dict
from swarm_agent.core import ControllerParams, RobotParams
from swarm_agent.procgroup import ProcessGroup

__all__ = ["main", "measure"]

_TICKS_S = 1e-2  # clock ticks of /proc/PID/stat (USER_HZ = 100 on Linux)


def _status(pid: int) -> dict[str, int]:
    """Peak and current RSS (KiB), threads, and context switches summed over the threads."""
    out: dict[str, int] = {"ctx": 0}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmHWM", "VmRSS", "Threads"):
            out[name] = int(value.split()[0])
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            text = (task / "status").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        out["ctx"] += sum(int(line.split()[1]) for line in text.splitlines()
                          if line.partition(":")[0].endswith("ctxt_switches"))
    return out


def _maps_numpy(pid: int) -> bool:
    """Whether a file of numpy (its package directory) is mapped into process ``pid``."""
    return any("/numpy/" in line for line in Path(f"/proc/{pid}/maps").read_text().splitlines())


def _task_cpu_s(pid: int, task: str) -> float:
    """CPU time (s) of one thread: ``schedstat``'s run time (ns), else ``stat``'s ticks."""
    base = f"/proc/{pid}/task/{task}"
    try:
        return int(Path(f"{base}/schedstat").read_text().split()[0]) * 1e-9
    except (OSError, ValueError, IndexError):  # a kernel without schedstats
        fields = Path(f"{base}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) * _TICKS_S  # utime, stime


def _thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU time (s) of each of the process's threads, by thread name.

    The name is the thread's ``comm`` (the main thread: ``main``); threads of one name are
    summed. Read from ``/proc/PID/task/TID/schedstat`` (nanoseconds), where the kernel has
    it: ``stat``'s clock ticks of 10 ms would make 0.1 % of a core the resolution of a
    10 s window.
    """
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = "main" if task.name == str(pid) else (task / "comm").read_text().strip()
            out[name] = out.get(name, 0.0) + _task_cpu_s(pid, task.name)
        except OSError:  # the thread ended meanwhile
            continue
    return out


def _cpu_s(pid: int) -> float:
    """CPU time (s) of the whole process: its threads' (:func:`_thread_cpu_s`) summed.

    A thread that ended during a window drops out of the sum (an agent's threads live as
    long as it does).
    """
    return sum(_thread_cpu_s(pid).values())


class _FirstCommands:
    """The monotonic time of each robot's first command after a mark, and the input ages.

    A command's input age is its ``stamp`` (wall clock at encoding) less the ``stamp`` of
    the world's state message of the same robot and tick ``k`` that it was computed from:
    how old the newest state was when the cycle used it (transport, the wait in the ring
    until the cycle, the cycle's own work). Recorded while ``ages`` is not None.
    """

    def __init__(self, session: Any, team: str) -> None:
        self.lock = threading.Lock()
        self.since: dict[int, float] = {}
        self.first: dict[int, float] = {}
        self.count: dict[int, int] = {}
        self.state_stamp: dict[tuple[int, int], float] = {}
        self.ages: dict[int, list[float]] | None = None
        self._sub = session.declare_subscriber(keys.robot_wildcard(team, "cmd"), self._on)
        self._states = session.declare_subscriber(keys.robot_wildcard(team, "state"),
                                                  self._on_state)

    def _on_state(self, sample: Any) -> None:
        try:
            m = schema.decode_state(sample.payload.to_bytes())
        except schema.SchemaError:
            return
        with self.lock:
            if len(self.state_stamp) > 10_000:
                self.state_stamp.clear()
            self.state_stamp[m.id, m.k] = m.stamp

    def _on(self, sample: Any) -> None:
        now = time.monotonic()
        try:
            cmd = schema.decode_cmd(sample.payload.to_bytes())
        except schema.SchemaError:
            return
        rid = cmd.id
        with self.lock:
            sent = self.state_stamp.get((rid, cmd.k))
            if self.ages is not None and sent is not None:
                self.ages.setdefault(rid, []).append(cmd.stamp - sent)
            self.count[rid] = self.count.get(rid, 0) + 1
            if rid in self.since and rid not in self.first and now >= self.since[rid]:
                self.first[rid] = now

    def mark(self, rid: int, t: float) -> None:
        with self.lock:
            self.since[rid] = t
            self.first.pop(rid, None)

    def wait(self, rid: int, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if rid in self.first:
                    return self.first[rid] - self.since[rid]
            time.sleep(0.01)
        raise TimeoutError(f"no command of robot {rid} within {timeout} s")

    def close(self) -> None:
        self._sub.undeclare()
        self._states.undeclare()


def _p50_p99(xs: list[float]) -> list[float] | None:
    """Median and 99th percentile of ``xs``, ms (None if empty)."""
    if not xs:
        return None
    ordered = sorted(xs)
    return [round(1e3 * ordered[int(p * (len(ordered) - 1))], 1) for p in (0.5, 0.99)]


def measure(pythons: list[str], *, per_python: int = 2, warmup: float = 5.0,
            window: float = 10.0, restarts: int = 1, logs: Path | None = None,
            controller: str | None = None,
            state_rate: float | None = None, bare: int = 0) -> dict[str, Any]:
    """Run the team and return the figures per install (see the module's docstring)."""
    n_agents = max(2, per_python * len(pythons))
    n = n_agents + bare
    team = "cost"
    duration = warmup + window + 20.0 * (1 + restarts) + 30.0
    with (tempfile.TemporaryDirectory() as tmp, embedded_router() as router,
          ProcessGroup(logs or Path(tmp)) as group):
        endpoint = router.endpoint
        session = router.session
        cfg = Path(tmp) / "team.json"
        cfg.write_text(json.dumps({"team": team, "connect": endpoint,
                                   **params_to_dict(ControllerParams(), RobotParams())}))
        common = ["--config", str(cfg)]
        agent_common = common
        if controller is not None:
            agent_cfg = Path(tmp) / "agents.json"
            agent_cfg.write_text(json.dumps({"team": team, "connect": endpoint}))
            agent_common = ["--config", str(agent_cfg), "--controller", controller]
        watch = LivelinessWatch(session, keys.alive_wildcard(team))
        cmds = _FirstCommands(session, team)
        group.start("shape", [sys.executable, "-m", "shape_server.cli", "--scenario", "S2",
                              *common])
        procs: dict[int, Any] = {}
        started: dict[int, float] = {}

        def start_agent(i: int) -> None:
            started[i] = time.monotonic()
            cmds.mark(i, started[i])
            py, _, path = pythons[i % len(pythons)].partition("@")
            env = {"PYTHONSAFEPATH": "1", **({"PYTHONPATH": path} if path else {})}
            procs[i] = group.start(f"agent-{i}-{started[i]:.0f}", [
                py, "-m", "swarm_agent.cli.agent_cmd", "--id", str(i),
                "--robots", str(n), "--mode", "realtime", *agent_common], env=env)

        for i in range(n_agents):
            start_agent(i)
        for i in range(n_agents, n):  # the floor: bare sessions (bench.bare_agent)
            started[i] = time.monotonic()
            cmds.mark(i, started[i])
            procs[i] = group.start(f"bare-{i}", [
                sys.executable, "-m", "swarm_agent.bench.bare_agent", endpoint, team, str(i),
                str(n)])
        watch.wait_for([keys.alive_key(team, "agent", i) for i in range(n)], timeout=120.0)
        group.start("world", [sys.executable, "-m", "world_sim.cli", "--scenario", "S2",
                              "--robots", str(n), "--mode", "realtime", "--duration",
                              repr(duration), "--out", str(Path(tmp) / "run"),
                              "--no-figures", *common,
                              *([] if state_rate is None else ["--state-rate", repr(state_rate)])])
        first_team = {i: cmds.wait(i, 60.0) for i in range(n)}
        time.sleep(warmup)  # a measurement window, not a wait on a condition
        pids = {i: procs[i].pid for i in range(n)}
        cpu0 = {i: _cpu_s(p) for i, p in pids.items()}
        thr0 = {i: _thread_cpu_s(p) for i, p in pids.items()}
        st0 = {i: _status(p) for i, p in pids.items()}
        with cmds.lock:
            cnt0 = dict(cmds.count)
            cmds.ages = {}
        t0 = time.monotonic()
        time.sleep(window)
        span = time.monotonic() - t0
        with cmds.lock:
            ages, cmds.ages = cmds.ages, None
        cpu1 = {i: _cpu_s(p) for i, p in pids.items()}
        thr1 = {i: _thread_cpu_s(p) for i, p in pids.items()}
        st1 = {i: _status(p) for i, p in pids.items()}
        cnt1 = dict(cmds.count)
        numpy_mapped = {i: _maps_numpy(p) for i, p in pids.items()}
        restart: dict[int, list[float]] = {}
        for r in range(restarts):
            for j in range(len(pythons)):
                i = (j + r * len(pythons)) % n_agents
                procs[i].terminate()
                procs[i].wait(timeout=20)
                start_agent(i)
                restart.setdefault(j, []).append(cmds.wait(i, 30.0))
        cmds.close()
        watch.close()
    out: dict[str, Any] = {"robots": n, "window_s": span, "warmup_s": warmup,
                           "state_rate_hz": state_rate, "load_avg_1min": os.getloadavg()[0],
                           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                           "installs": {}}
    groups = [(py, [i for i in range(n_agents) if i % len(pythons) == j])
              for j, py in enumerate(pythons)]
    if bare:
        groups.append(("bare", list(range(n_agents, n))))
    for j, (py, ids) in enumerate(groups):
        out["installs"][py] = {
            "cpu_pct": [round(100 * (cpu1[i] - cpu0[i]) / span, 3) for i in ids],
            "cpu_pct_mean": round(statistics.fmean(100 * (cpu1[i] - cpu0[i]) / span
                                                   for i in ids), 3),
            "thread_cpu_pct": [{name: round(100 * (v - thr0[i].get(name, 0.0)) / span, 3)
                                for name, v in sorted(thr1[i].items())} for i in ids],
            "ctx_switches_per_s": [round((st1[i]["ctx"] - st0[i]["ctx"]) / span, 1)
                                   for i in ids],
            "threads": [st1[i]["Threads"] for i in ids],
            "peak_rss_mb": [round(st1[i]["VmHWM"] * 1024 / 1e6, 1) for i in ids],
            "numpy_mapped": [numpy_mapped[i] for i in ids],
            "input_age_ms_p50_p99": [_p50_p99(ages.get(i, [])) for i in ids],
            "commands_per_s": [round((cnt1.get(i, 0) - cnt0.get(i, 0)) / span, 2) for i in ids],
            "team_start_first_cmd_s": [round(first_team[i], 3) for i in ids],
            "restart_first_cmd_s": [round(x, 3) for x in restart.get(j, [])],
        }
    return out


def main() -> None:
    """Command line: run :func:`measure` and print its figures as JSON."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--python", action="append", required=True,
                    help="interpreter whose install runs agents, PY or PY@PYTHONPATH (repeat "
                         "for an A/B)")
    ap.add_argument("--per-python", type=int, default=2)
    ap.add_argument("--warmup", type=float, default=5.0)
    ap.add_argument("--window", type=float, default=10.0)
    ap.add_argument("--restarts", type=int, default=1)
    ap.add_argument("--logs", type=Path, help="keep every process's output in this directory")
    ap.add_argument("--state-rate", type=float,
                    help="the world-sim's real-time state rate, Hz (world-sim --state-rate; "
                         "default: its own, the agents' 10 Hz)")
    ap.add_argument("--bare", type=int, default=0,
                    help="also run N bare zenoh sessions as robots (bench.bare_agent: the "
                         "transport's floor), reported as 'bare'")
    ap.add_argument("--controller", help="every agent runs this preset (default: the config's "
                                         "settings of this tree)")
    a = ap.parse_args()
    if a.logs is not None:
        a.logs.mkdir(parents=True, exist_ok=True)
    print(json.dumps(measure(a.python, per_python=a.per_python, warmup=a.warmup,
                             window=a.window, restarts=a.restarts, logs=a.logs,
                             controller=a.controller, state_rate=a.state_rate,
                             bare=a.bare), indent=1))


if __name__ == "__main__":
    main()
