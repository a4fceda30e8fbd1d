"""The agent-cost bench's readers of /proc (swarm_agent/bench/agent_cost.py), on this process."""

import os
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
