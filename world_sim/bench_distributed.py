"""Measure the distributed runtime: tick time, real-time factor, RSS per agent, jitter.

Run ``python -m world_sim.bench_distributed --robots 21 --duration 60`` and read the JSON it
prints (docs/benchmarks.md records the figures). It runs ``swarm run`` in lockstep, then in
real time, and samples the peak RSS (``VmHWM``) of every child process while they run.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from swarm_agent.core import ControllerParams, get_scenario
from swarm_agent.launcher import RunConfig, launch

__all__ = ["main", "measure"]


def _children_rss_kib(parent: int) -> dict[str, int]:
    out: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            status = (entry / "status").read_text()
        except OSError:
            continue
        if b"--parent-pid" not in argv or argv[argv.index(b"--parent-pid") + 1] != str(
                parent).encode():
            continue
        role = next((a.decode() for a in argv if a.startswith((b"swarm_agent.", b"world_sim.",
                                                                b"shape_server."))), "?")
        for line in status.splitlines():
            if line.startswith("VmHWM:"):
                out[f"{role}:{entry.name}"] = int(line.split()[1])
    return out


def _cpu_s(pid: str) -> float | None:
    """User + system CPU time of a process so far, s."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(*, scenario: str, robots: int, duration: float, mode: str, gains: str,
            rate_hz: float = 10.0) -> dict[str, Any]:
    """Run one distributed run and return its timing and memory figures."""
    peak: dict[str, int] = {}
    cpu: dict[str, list[tuple[float, float]]] = {}  # (wall, cpu) samples per process
    done = threading.Event()

    def sample() -> None:
        while not done.wait(0.5):
            now = time.monotonic()
            for k, v in _children_rss_kib(os.getpid()).items():
                peak[k] = max(peak.get(k, 0), v)
                used = _cpu_s(k.rsplit(":", 1)[1])
                if used is not None:
                    cpu.setdefault(k, []).append((now, used))

    with tempfile.TemporaryDirectory() as tmp:
        cfg = RunConfig(scenario=get_scenario(scenario), robots=robots, out=Path(tmp) / "run",
                        mode=mode, duration=duration, params=ControllerParams(gains=gains),
                        figures=False, team=f"bench-{mode}", agent_rate_hz=rate_hz,
                        startup_timeout_s=max(120.0, 3.0 * robots))
        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            summary = launch(cfg)
        finally:
            done.set()
            sampler.join()
    d = summary["distributed"]
    agents = [v for k, v in peak.items() if k.startswith("swarm_agent.")]
    jitter = [h["timing"].get("jitter_p99_ms") for h in d["agent_health"].values()]
    # CPU share of each agent over the second half of its samples (start-up left out).
    shares = []
    for k, smp in cpu.items():
        (t0, c0), (t1, c1) = smp[len(smp) // 2], smp[-1]
        if k.startswith("swarm_agent.") and t1 - t0 > 2.0:
            shares.append(100.0 * (c1 - c0) / (t1 - t0))
    cycles = max(1.0, duration * rate_hz)
    missed = [100.0 * h["counters"].get("missed_cycles", 0) / cycles
              for h in d["agent_health"].values() if "missed_cycles" in h.get("counters", {})]
    return {
        "mode": mode, "robots": robots, "duration_s": duration, "gains": gains,
        "tick_ms": d["tick_ms"], "wall_time_s": d["wall_time_s"],
        "real_time_factor": d["real_time_factor"], "missing_commands": d["missing_commands"],
        "abs_error_mm": summary["table1"]["abs_error_mm"],
        "agent_peak_rss_mib": {"max": max(agents) / 1024, "mean": sum(agents) / len(agents) / 1024}
        if agents else None,
        "world_jitter_ms": d.get("jitter_ms"),
        "agent_loop_jitter_p99_ms_max": max((j for j in jitter if j is not None), default=None),
        "agent_step_p50_ms": [h["timing"].get("step_p50_ms") for h in d["agent_health"].values()
                              ][:3],
        "agent_cpu_pct_mean": sum(shares) / len(shares) if shares else None,
        "agent_miss_pct_max": (max(missed) if missed else None) if mode == "realtime" else None,
    }


def main() -> None:
    """Command-line entry point: print the figures of both modes as JSON."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="S2")
    ap.add_argument("--robots", type=int, default=21)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--gains", default="fuzzy")
    ap.add_argument("--modes", default="lockstep,realtime")
    a = ap.parse_args()
    res = [measure(scenario=a.scenario, robots=a.robots, duration=a.duration, mode=m,
                   gains=a.gains) for m in a.modes.split(",")]
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()


def wire_bytes(robots: int) -> dict[str, float]:
    """Payload sizes of one tick's messages, from the real encoders (zenoh framing excluded).

    Per lockstep tick the world-sim publishes one state and one sensed message per robot and
    one tick message; each agent publishes one command (with its diagnostics). The router
    delivers each state to three agents (the robot and its two ring neighbours), each sensed
    message to its robot and each command to the world-sim.
    """
    from swarm_agent.bus import schema

    state = len(schema.encode_state(schema.StateMsg(3, 1234, 61.7, 1.7e9, (8.123456, -2.5, 1.2),
                                                    (0.51, -0.49), 0.2991993)))
    sensed = len(schema.encode_sensed(schema.SensedMsg(3, 1234, 61.7, 1.7e9, (7.9, -2.1), 5.0)))
    diag = schema.CmdDiag((8.1, -2.4, 1.3), (0.01, 0.02, 0.03), (0.0, 0.01, 0.02), (1.0, 1.1, 1.2),
                          (0.5, 0.6, 0.7), (0.0, 0.3, 0.0), False, False, False, 0.6)
    cmd = len(schema.encode_cmd(schema.CmdMsg(3, 1234, 61.7, 1.7e9, (0.51, -0.49), 0, diag)))
    tick = len(schema.encode_tick(schema.TickMsg(1234, 61.7, 1.7e9, 0.05, robots, "lockstep", False)))
    published = robots * (state + sensed + cmd) + tick
    delivered = robots * (3 * state + sensed + cmd)
    return {"bytes_state": state, "bytes_sensed": sensed, "bytes_cmd": cmd, "bytes_tick": tick,
            f"bytes_published_per_tick_{robots}": published,
            f"bytes_delivered_per_tick_{robots}": delivered}
