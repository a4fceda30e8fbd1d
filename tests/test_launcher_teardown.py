"""Ctrl-C always ends a run: the launcher's teardown watchdog, on a real process.

A KeyboardInterrupt can land between a lock's acquire and its release; a teardown that then
waits on that lock would hang. The child below stands for such a teardown: on Ctrl-C it
blocks on a lock that is never released. The watchdog must print the stacks, kill the
children's process groups and exit 130 within its bound.
"""

import contextlib
import os
import signal
import subprocess
import sys
import time

from prockit import wait_until

CHILD = r"""
import os, sys, threading, time
from pathlib import Path
import swarm_agent.procgroup as procgroup
procgroup.TEARDOWN_BOUND_S = float(sys.argv[2])
stuck = threading.Lock()
stuck.acquire()
with procgroup.interrupts_end_the_run():
    group = procgroup.ProcessGroup(Path(sys.argv[1]))
    group.start("sleeper", ["sleep", "600"])
    try:  # ready only inside the try: a Ctrl-C right after the print is caught
        print(group.children["sleeper"].pid, flush=True)
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:
        stuck.acquire()  # a teardown that never ends
"""


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as fh:  # a zombie is not alive
        return fh.read().split(")")[-1].split()[0] != "Z"


def _kill(pid):
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def test_a_hung_teardown_is_ended_by_the_watchdog(tmp_path):
    sleeper = None
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path), "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        sleeper = int(proc.stdout.readline())
        assert _alive(sleeper)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        took = time.monotonic() - t0
        assert proc.returncode == 130
        assert 1.5 < took < 40.0  # the 2 s bound (and a loaded machine), not a hang
        text = err.decode()
        assert "teardown did not finish within 2 s" in text
        hung_line = 1 + CHILD.splitlines().index("        stuck.acquire()  # a teardown that never ends")
        assert f'File "<string>", line {hung_line} in <module>' in text  # where it hung
        assert "interrupted; every child's process group was killed" in text
        wait_until(lambda: not _alive(sleeper), timeout=10, what="the sleeper to be killed")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        if sleeper is not None:  # its own session: not in the child's group
            _kill(sleeper)


def test_a_teardown_that_ends_disarms_the_watchdog(tmp_path):
    code = CHILD.replace("stuck.acquire()  # a teardown that never ends",
                         "group.stop(); print('stopped', flush=True)")
    code += "\ntime.sleep(3)\nprint('still here', flush=True)\n"  # past the 2 s bound
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path), "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    sleeper = None
    try:
        sleeper = int(proc.stdout.readline())
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err.decode()
        assert out.decode().splitlines() == ["stopped", "still here"]
        assert "teardown did not finish" not in err.decode()
        assert not _alive(sleeper)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        if sleeper is not None:
            _kill(sleeper)
