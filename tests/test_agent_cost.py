"""The per-agent benches: agent_cost's readers of /proc (on this process) and the tick floor probe."""

import json
import os
import subprocess
import sys
import threading
import time

from swarm_agent.bench.agent_cost import _cpu_s, _thread_cpu_s


def test_each_threads_cpu_is_read_and_the_main_thread_is_named_main():
    done, release = threading.Event(), threading.Event()

    def spin():
        t0 = time.thread_time()
        while time.thread_time() - t0 < 0.3:
            pass
        done.set()
        release.wait(60.0)  # alive until read

    before = _thread_cpu_s(os.getpid())
    worker = threading.Thread(target=spin)
    worker.start()
    assert done.wait(60.0)
    during = _thread_cpu_s(os.getpid())  # read while the worker is still alive
    release.set()
    worker.join(60.0)
    assert "main" in before
    assert "main" in during
    others = sum(v for k, v in during.items() if k != "main")
    assert others - sum(v for k, v in before.items() if k != "main") >= 0.2
    # the threads' times add up to the process's, within the clock's ticks per thread
    assert abs(sum(during.values()) - _cpu_s(os.getpid())) <= 0.5


def test_the_tick_floor_probe_runs_both_layouts_with_real_agent_processes():
    """`python -m swarm_agent.bench.tick_floor`: a router, 3 agent processes, both layouts."""
    out = subprocess.run([sys.executable, "-m", "swarm_agent.bench.tick_floor", "--robots", "3",
                          "--ticks", "5", "--plain-every", "2", "state", "bundle"],
                         capture_output=True, text=True, timeout=240, check=True)
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert [r["layout"] for r in rows] == ["state", "bundle"]
    for r in rows:
        assert r["robots"] == 3
        assert r["ticks"] == 5
        assert r["tick_ms_p50"] > 0.0
        assert r["agents_cpu_ms_per_tick"] >= 0.0
        # agents 0 and 2 on zenoh's plain callback, agent 1 on the kept thread state
        assert r["agent_cpu_ms_per_tick_plain"] >= 0.0
        assert r["agent_cpu_ms_per_tick_kept"] >= 0.0


def test_the_thread_split_is_per_tick_per_process_and_leaves_out_new_threads():
    from swarm_agent.bench.distributed import thread_split

    before = {"1": ("agent", {"11": ("app-0", 1.0, 100), "12": ("python", 0.5, 10)}),
              "2": ("agent", {"21": ("app-0", 2.0, 200)}),
              "3": ("world", {"31": ("rx-0", 0.0, 0)})}
    after = {"1": ("agent", {"11": ("app-0", 1.2, 300), "12": ("python", 0.5, 10),
                             "13": ("app-1", 9.0, 9)}),  # started inside the window: left out
             "2": ("agent", {"21": ("app-0", 2.4, 400)}),
             "3": ("world", {"31": ("rx-0", 0.1, 42)}),
             "4": ("shape", {"41": ("python", 5.0, 5)})}  # a process that started: left out
    out = thread_split(before, after, ticks=100)
    assert out["cpu_ms_per_tick_by_thread"] == {
        "agent": {"app-0": 3.0, "python": 0.0}, "world": {"rx-0": 1.0}}  # (0.2 + 0.4) / 2 procs
    assert out["switches_per_tick_by_thread"] == {
        "agent": {"app-0": 2.0, "python": 0.0}, "world": {"rx-0": 0.42}}


def test_the_tick_floor_probe_refuses_a_team_of_one():
    out = subprocess.run([sys.executable, "-m", "swarm_agent.bench.tick_floor", "--robots", "1",
                          "state"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "--robots must be at least 2" in out.stderr
