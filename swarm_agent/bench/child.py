"""A command run as a child process, measured: its output, exit code, wall time, peak RSS, CPU.

:func:`run_child` runs any command to its end and reads its resource usage from ``wait4``
(the child's own, not this process's); :func:`sim_e2e_run` runs ``swarm sim`` that way, as a
user's command takes it, from spawn to exit. The benchmark suite (:mod:`.suite`) uses both.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

__all__ = ["Child", "run_child", "sim_e2e_run", "sim_e2e_wall"]


#: ``swarm`` as its console script starts it, in the running interpreter.
_SWARM = ("-c", "import sys; from swarm_agent.cli.main import main; sys.exit(main())")


class Child(NamedTuple):
    """What :func:`run_child` saw of a child process."""

    out: str
    err: str
    code: int
    wall: float  # s, spawn to exit
    rss_mb: float  # the child's own peak resident memory (wait4's ru_maxrss), MB
    cpu_s: float  # the child's user + system CPU time, s (all its threads)


def run_child(cmd: list[str], *, env: dict[str, str] | None = None,
              timeout: float = 3600.0) -> Child:
    """Run ``cmd`` to its end; its output, exit code, wall time and peak RSS (``wait4``).

    Killed after ``timeout`` s (its exit code is then the signal's).
    """
    import threading

    t0 = time.perf_counter()
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env)
    timer = threading.Timer(timeout, child.kill)
    timer.start()
    try:
        out, err = _read_both(child)
        _, status, usage = os.wait4(child.pid, 0)  # reaps it, with its resource usage
    finally:
        timer.cancel()
    child.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    return Child(out, err, child.returncode, wall, usage.ru_maxrss * 1024 / 1e6,  # KiB
                 usage.ru_utime + usage.ru_stime)


def _read_both(child: subprocess.Popen[str]) -> tuple[str, str]:
    """A child's whole stdout and stderr, read in two threads (neither pipe fills)."""
    import threading

    stdout, stderr = child.stdout, child.stderr
    assert stdout is not None
    assert stderr is not None
    got: dict[str, str] = {}
    reader = threading.Thread(target=lambda: got.update(err=stderr.read()))
    reader.start()
    with stdout:
        out = stdout.read()
    reader.join()
    stderr.close()
    return out, got.get("err", "")


def sim_e2e_run(args: list[str], *, compiled: bool = False, env: dict[str, str] | None = None,
                timeout: float = 3600.0) -> Child:
    """``swarm sim ARGS --no-figures`` in a child (:func:`run_child`): wall, peak RSS, CPU.

    From spawn to exit: the interpreter, the imports, the run, its log and ``summary.json``
    (checked to be there), as a user's command takes. ``compiled`` adds ``--jit``.
    """
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        cmd = [sys.executable, *_SWARM, "sim", *args, "--no-figures", "--quiet", "--out",
               str(out)]
        if compiled:
            cmd.append("--jit")
        got = run_child(cmd, env={**os.environ, **(env or {}), "MPLBACKEND": "Agg"},
                        timeout=timeout)
        if got.code != 0 or not (out / "summary.json").is_file():
            tail = (got.err.strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"swarm sim {' '.join(args)} failed (exit {got.code}): {tail}")
    return got


def sim_e2e_wall(n: int, duration: float, *, compiled: bool = False,
                 env: dict[str, str] | None = None, timeout: float = 3600.0) -> float:
    """Wall seconds of ``swarm sim S2 --robots n --duration d --no-figures`` in a child (:func:`sim_e2e_run`)."""
    return sim_e2e_run(["S2", "--robots", str(n), "--duration", f"{duration:g}"],
                       compiled=compiled, env=env, timeout=timeout).wall
