"""Measure the distributed runtime: tick time, real-time factor, CPU and memory per process.

Run ``python -m swarm_agent.bench.distributed --robots 21 --duration 60`` and read the JSON it
prints (docs/benchmarks.md records the figures). It runs ``swarm run`` in lockstep, then in
real time, samples the peak RSS (``VmHWM``) and the proportional set size (``Pss``, shared
pages divided among the processes that map them) of every child process while they run,
and reads every process's CPU time (``/proc/<pid>/stat``) at a quarter and at three
quarters of the run, so that start-up is left out of the CPU figures. The same two snapshots
split each role's CPU per tick by thread (zenoh's ``rx``/``tx``/``app`` workers, the
interpreter's ``python`` threads) with their voluntary context switches (wake-ups) per tick.

A/B in the same minutes: ``--tree /tmp/old --tree . --pairs 3 --modes lockstep`` runs the
team from each source tree in turn (another tree whole, first on ``PYTHONPATH`` in a child
interpreter: its own launcher and ``measure``) and ends with a summary per tree.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from swarm_agent.bus import schema
from swarm_agent.core import ControllerParams, get_scenario
from swarm_agent.launcher import RunConfig, launch

__all__ = ["main", "measure", "wire_bytes"]

_ROLES = (b"swarm_agent.", b"world_sim.", b"shape_server.")


def _children(parent: int) -> dict[str, str]:
    """``{pid: role}`` of the processes started by the launcher ``parent``, and itself."""
    out = {str(parent): "router"}  # the launcher hosts the embedded router
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"--parent-pid" not in argv or argv[argv.index(b"--parent-pid") + 1] != str(
                parent).encode():
            continue
        role = next((a.decode() for a in argv if a.startswith(_ROLES)), "?")
        out[entry.name] = {"swarm_agent.cli.agent_cmd": "agent", "world_sim.cli": "world",
                           "shape_server.cli": "shape"}.get(role, role)
    return out


def _memory_kib(pid: str) -> tuple[int, int] | None:
    """Peak RSS (``VmHWM``) and current PSS of a process, KiB."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        rollup = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    hwm = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:"))
    pss = next((int(line.split()[1]) for line in rollup.splitlines() if line.startswith("Pss:")),
               0)
    return hwm, pss


def _cpu_s(pid: str) -> float | None:
    """User + system CPU time of a process so far, s."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _cpu_snapshot(parent: int) -> dict[str, tuple[str, float]]:
    out = {}
    for pid, role in _children(parent).items():
        used = _cpu_s(pid)
        if used is not None:
            out[pid] = (role, used)
    return out


def _threads(pid: str) -> dict[str, tuple[str, float, int]]:
    """``{tid: (name, CPU s, voluntary context switches)}`` of a process's threads."""
    out: dict[str, tuple[str, float, int]] = {}
    tick = os.sysconf("SC_CLK_TCK")
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return out
    for task in tasks:
        try:
            stat = (task / "stat").read_text()
            status = (task / "status").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat.rsplit(")", 1)[1].split()
        switches = next((int(line.split()[1]) for line in status.splitlines()
                         if line.startswith("voluntary_ctxt_switches:")), 0)
        out[task.name] = (name, (int(fields[11]) + int(fields[12])) / tick, switches)
    return out


def _thread_snapshot(parent: int) -> dict[str, tuple[str, dict[str, tuple[str, float, int]]]]:
    return {pid: (role, _threads(pid)) for pid, role in _children(parent).items()}


def thread_split(before: dict[str, tuple[str, dict[str, tuple[str, float, int]]]],
                 after: dict[str, tuple[str, dict[str, tuple[str, float, int]]]],
                 ticks: int) -> dict[str, dict[str, dict[str, float]]]:
    """CPU (ms) and voluntary context switches per tick, per process of a role and thread name.

    Threads are grouped by name within a role (zenoh's ``rx-0``, ``tx-0``, ``app-0`` ...,
    ``python`` for the interpreter's threads) and averaged over the role's processes; a
    thread that started or ended inside the window is left out.
    """
    cpu: dict[str, dict[str, float]] = {}
    switches: dict[str, dict[str, float]] = {}
    procs: dict[str, int] = {}
    for pid, (role, threads) in after.items():
        if pid not in before:
            continue
        procs[role] = procs.get(role, 0) + 1
        for tid, (name, used, sw) in threads.items():
            old = before[pid][1].get(tid)
            if old is None:
                continue
            cpu.setdefault(role, {})[name] = cpu.get(role, {}).get(name, 0.0) + used - old[1]
            switches.setdefault(role, {})[name] = (switches.get(role, {}).get(name, 0.0)
                                                   + sw - old[2])
    per = max(1, ticks)
    return {"cpu_ms_per_tick_by_thread": {
                r: {n: round(1e3 * v / per / procs[r], 3) for n, v in sorted(t.items())}
                for r, t in sorted(cpu.items())},
            "switches_per_tick_by_thread": {
                r: {n: round(v / per / procs[r], 2) for n, v in sorted(t.items())}
                for r, t in sorted(switches.items())}}


def measure(*, scenario: str, robots: int, duration: float, mode: str, gains: str,
            rate_hz: float = 10.0, agent_nice: int = 0) -> dict[str, Any]:
    """Run one distributed run and return its timing, CPU and memory figures."""
    peak: dict[str, int] = {}
    pss: dict[str, int] = {}
    roles: dict[str, str] = {}
    done = threading.Event()
    marks: dict[float, tuple[int, float, dict[str, tuple[str, float]]]] = {}

    def sample() -> None:
        while not done.wait(0.5):
            for pid, role in _children(os.getpid()).items():
                mem = _memory_kib(pid)
                if mem is not None:
                    roles[pid] = role
                    peak[pid] = max(peak.get(pid, 0), mem[0])
                    pss[pid] = max(pss.get(pid, 0), mem[1])

    threads: dict[float, Any] = {}

    def progress(k: int, total: int) -> None:
        for frac in (0.25, 0.75):
            if frac not in marks and k >= int(total * frac):
                marks[frac] = (k, time.monotonic(), _cpu_snapshot(os.getpid()))
                threads[frac] = _thread_snapshot(os.getpid())

    with tempfile.TemporaryDirectory() as tmp:
        cfg = RunConfig(scenario=get_scenario(scenario), robots=robots, out=Path(tmp) / "run",
                        mode=mode, duration=duration, params=ControllerParams(gains=gains),
                        figures=False, team=f"bench-{mode}", agent_rate_hz=rate_hz,
                        agent_nice=agent_nice, startup_timeout_s=max(120.0, 3.0 * robots))
        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            summary = launch(cfg, progress=progress)
        finally:
            done.set()
            sampler.join()
    d = summary["distributed"]
    agents = [pid for pid, role in roles.items() if role == "agent"]
    health = d["agent_health"].values()
    jitter = [h["timing"].get("jitter_p99_ms") for h in health]
    cycles = max(1.0, duration * rate_hz)
    missed = [100.0 * h["counters"].get("missed_cycles", 0) / cycles
              for h in health if "missed_cycles" in h.get("counters", {})]
    cpu: dict[str, Any] = {}
    if 0.25 in marks and 0.75 in marks:
        (k0, t0, c0), (k1, t1, c1) = marks[0.25], marks[0.75]
        ticks, wall = max(1, k1 - k0), t1 - t0
        by_role: dict[str, list[float]] = {}
        for pid, (role, used) in c1.items():
            if pid in c0:
                by_role.setdefault(role, []).append(used - c0[pid][1])
        # CPU time per tick (ms) and share of one core (%), per process of each role
        cpu = {"cpu_ms_per_tick": {r: 1e3 * statistics.mean(v) / ticks for r, v in by_role.items()},
               "cpu_pct": {r: 100.0 * statistics.mean(v) / wall for r, v in by_role.items()},
               "cpu_ms_per_tick_all": 1e3 * sum(map(sum, by_role.values())) / ticks,
               "cpu_window_ticks": ticks,
               **thread_split(threads[0.25], threads[0.75], ticks)}
    agent_cpu = cpu.get("cpu_pct", {}).get("agent")
    return {
        "mode": mode, "robots": robots, "duration_s": duration, "gains": gains,
        "agent_nice": agent_nice, "loadavg_start_end": None,
        "tick_ms": d["tick_ms"], "wall_time_s": d["wall_time_s"],
        "real_time_factor": d["real_time_factor"], "missing_commands": d["missing_commands"],
        "stale_commands": d.get("stale_commands"), "deadline_misses": d.get("deadline_misses"),
        "abs_error_mm": summary["table1"]["abs_error_mm"],
        "agent_peak_rss_mib": {"max": max(peak[p] for p in agents) / 1024,
                               "mean": statistics.mean(peak[p] for p in agents) / 1024}
        if agents else None,
        "agent_pss_mib_mean": statistics.mean(pss[p] for p in agents) / 1024 if agents else None,
        "world_jitter_ms": d.get("jitter_ms"),
        "agent_loop_jitter_p99_ms_max": max((j for j in jitter if j is not None), default=None),
        "agent_step_p50_ms": statistics.median(
            h["timing"]["step_p50_ms"] for h in health
            if h["timing"].get("step_p50_ms") is not None) if health else None,
        **cpu,
        "agent_cpu_pct_mean": agent_cpu,
        "agent_miss_pct_max": (max(missed) if missed else None) if mode == "realtime" else None,
    }


def wire_bytes(robots: int) -> dict[str, float]:
    """Payload sizes of one tick's messages, from the real encoders (zenoh framing excluded).

    Per lockstep tick the world-sim publishes one state per robot, carrying the robot's
    sensed closest robot, and one tick message; each agent publishes one command (with its
    diagnostics). The router delivers each state to three agents (the robot and its two
    ring neighbours), each command to the world-sim and the tick to the launcher and the
    shape server. ``bytes_sensed`` is the separate sensed message a robot driver may still
    send (docs/protocol.md); the world-sim no longer does.
    """
    reading = schema.Reading((7.9, -2.1), 5.0)
    state = len(schema.encode_state(schema.StateMsg(3, 1234, 61.7, 1.7e9, (8.123456, -2.5, 1.2),
                                                    (0.51, -0.49), 0.2991993, reading)))
    sensed = len(schema.encode_sensed(schema.SensedMsg(3, 1234, 61.7, 1.7e9, (7.9, -2.1), 5.0)))
    diag = schema.CmdDiag((8.1, -2.4, 1.3), (0.01, 0.02, 0.03), (0.0, 0.01, 0.02), (1.0, 1.1, 1.2),
                          (0.5, 0.6, 0.7), (0.0, 0.3, 0.0), False, False, False, 0.6)
    cmd = len(schema.encode_cmd(schema.CmdMsg(3, 1234, 61.7, 1.7e9, (0.51, -0.49), 0, diag)))
    tick = len(schema.encode_tick(schema.TickMsg(1234, 61.7, 1.7e9, 0.05, robots, "lockstep",
                                                 False)))
    published = robots * (state + cmd) + tick
    delivered = robots * (3 * state + cmd) + 2 * tick
    return {"bytes_state": state, "bytes_sensed": sensed, "bytes_cmd": cmd, "bytes_tick": tick,
            f"messages_published_per_tick_{robots}": 2 * robots + 1,
            f"messages_delivered_per_tick_{robots}": 4 * robots + 2,
            f"bytes_published_per_tick_{robots}": published,
            f"bytes_delivered_per_tick_{robots}": delivered}


def main() -> None:
    """Command-line entry point: print the figures of both modes as JSON."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="S2")
    ap.add_argument("--robots", type=int, default=21)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--gains", default="fuzzy")
    ap.add_argument("--modes", default="lockstep,realtime")
    ap.add_argument("--agent-nice", type=int, default=0)
    ap.add_argument("--tree", action="append", default=[], metavar="DIR",
                    help="A/B: run the team's processes from this source tree (on PYTHONPATH; "
                         "'.' is the installed one), repeatable; the trees alternate, "
                         "--pairs times, and a summary per tree follows the runs.")
    ap.add_argument("--pairs", type=int, default=1)
    a = ap.parse_args()
    if a.pairs < 1:
        ap.error("--pairs must be at least 1")
    for tree in a.tree:
        if tree != "." and not (Path(tree) / "swarm_agent" / "__init__.py").is_file():
            ap.error(f"--tree {tree}: no swarm_agent package there")
    trees = a.tree or ["."]
    res = []
    for _ in range(a.pairs):
        for tree in trees:
            for m in a.modes.split(","):
                res.append(_run_in(tree, scenario=a.scenario, robots=a.robots,
                                   duration=a.duration, mode=m, gains=a.gains,
                                   agent_nice=a.agent_nice))
    if not a.tree:
        print(json.dumps(res, indent=1))
        return
    summary = {}
    for tree in trees:
        for m in a.modes.split(","):
            runs = [r for r in res if r["tree"] == tree and r["mode"] == m]
            summary[f"{tree} {m}"] = {
                "tick_ms_p50": [round(r["tick_ms"]["p50"], 2) for r in runs],
                "real_time_factor": [round(r["real_time_factor"], 3) for r in runs],
                "cpu_ms_per_tick_all": [round(r.get("cpu_ms_per_tick_all", math.nan), 2)
                                        for r in runs],
                "loadavg_start_end": [[round(x, 1) for x in r["loadavg_start_end"]]
                                      for r in runs]}
    print(json.dumps({"runs": res, "summary": summary}, indent=1))


_IN_TREE = ("import json, sys\n"
            "from swarm_agent.bench.distributed import measure\n"
            "print(json.dumps(measure(**json.loads(sys.argv[1]))))\n")


def _run_in(tree: str, **kw: Any) -> dict[str, Any]:
    """:func:`measure` from source tree ``tree`` (``.``: this one), with the load around it.

    Another tree runs whole in a child interpreter with ``tree`` first on ``PYTHONPATH``:
    its own launcher (and router), world-sim, shape server and agents, and its own
    ``measure`` (an older one may not split the CPU by thread).
    """
    load0 = os.getloadavg()[0]
    if tree == ".":
        r = measure(**kw)
    else:
        env = {**os.environ, "PYTHONPATH": str(Path(tree).resolve())}
        done = subprocess.run([sys.executable, "-c", _IN_TREE, json.dumps(kw)], env=env,
                              cwd=tree, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"--tree {tree}: the measurement failed:\n{done.stderr[-2000:]}")
        r = json.loads(done.stdout.strip().splitlines()[-1])
    r["loadavg_start_end"] = [load0, os.getloadavg()[0]]
    r["tree"] = tree
    return r


if __name__ == "__main__":
    main()
