"""Process helpers of the multi-process tests: bounded waits, stdout readers and teardown.

Every child a test starts runs in its own session (``start_new_session=True``), so that
:func:`stop_group` can end it with everything it spawned, by process group.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import subprocess
import threading
import time
from pathlib import Path


def wait_until(predicate, *, timeout, what, poll=0.05):
    """Poll a condition, bounded; for conditions no single message announces.

    Returns the predicate's first truthy value; raises TimeoutError after ``timeout`` s.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def stop_group(proc, *, grace=20.0):
    """End ``proc`` and its process group: SIGTERM, then SIGKILL after ``grace`` s (0: at once).

    The group is signalled even when ``proc`` itself has exited, since a child it started may
    still be alive in it.
    """
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM if grace > 0 else signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=max(grace, 0.1))
    with contextlib.suppress(ProcessLookupError):  # whatever is left of the group
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


class Lines:
    """A child's stdout lines (text or bytes pipe), read on a thread, with bounded waits.

    ``output`` keeps every line as read; ``q`` hands them out stripped, then ``None`` at EOF.
    """

    def __init__(self, proc, *, timeout):
        self.timeout = timeout
        self.output: list[str] = []
        self.q: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc):
        for raw in proc.stdout:
            line = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
            self.output.append(line)
            self.q.put(line.strip())
        self.q.put(None)

    def join(self, timeout=10.0):
        """Wait for EOF (once the process and its group are gone)."""
        self._thread.join(timeout=timeout)

    def next(self, timeout=None):
        """The next line; fails if the process ended first."""
        line = self.q.get(timeout=self.timeout if timeout is None else timeout)
        assert line is not None, "the process ended early"
        return line

    def until(self, predicate, *, what, timeout=None):
        """The first line for which ``predicate`` holds, within ``timeout`` s."""
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.q.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                raise TimeoutError(f"timed out after {timeout} s waiting for {what}") from None
            assert line is not None, f"the process ended while waiting for {what}"
            if predicate(line):
                return line


class ReadyProcess:
    """A child in its own session that prints a line starting with ``ready`` once it serves.

    ``ready_line`` is that line; the later lines are in ``lines``. ``close`` (or leaving the
    ``with`` block) ends the whole process group: SIGTERM, SIGKILL after ``grace`` s.
    """

    def __init__(self, argv, *, ready, timeout, grace=20.0, env=None, stdin=subprocess.DEVNULL):
        self.what = " ".join([Path(argv[0]).name, *argv[1:2]])
        self.grace = grace
        self.proc = subprocess.Popen(argv, stdin=stdin, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, env=env, start_new_session=True)
        self.lines = Lines(self.proc, timeout=timeout)
        try:
            self.ready_line = self.lines.until(lambda s: s.startswith(ready),
                                               what=f"{self.what} to be ready")
        except (TimeoutError, AssertionError) as exc:
            self.close()
            raise RuntimeError(f"{self.what} did not start ({exc}): "
                               f"{''.join(self.output)[-2000:]}") from None
        except BaseException:
            self.close()
            raise

    @property
    def output(self):
        """Every line the process printed so far (stdout and stderr)."""
        return self.lines.output

    def close(self, grace=None):
        """End the process group, then close the pipes."""
        stop_group(self.proc, grace=self.grace if grace is None else grace)
        self.lines.join()
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Served(ReadyProcess):
    """A server process that prints ``<prefix><url>`` once it listens; ``url`` is that URL."""

    def __init__(self, argv, *, prefix, timeout=90.0):
        super().__init__(argv, ready=prefix, timeout=timeout)
        self.url = self.ready_line.split()[1]


def end_run(proc, *, grace=0.0):
    """End a ``swarm run`` (or a shell around one): its group, then its team.

    The run's children each live in their own session, so they are found by the
    ``--parent-pid`` they were given, and killed too. The pipes are closed.
    """
    stop_group(proc, grace=grace)
    for pid, _ in processes_of(proc.pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    for pipe in (proc.stdin, proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()


def processes_of(parent_pid):
    """Pids and argv of live processes started with ``--parent-pid parent_pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        mine = b"--parent-pid" in argv and argv[argv.index(b"--parent-pid") + 1] == str(
            parent_pid).encode()
        if mine and state != "Z":
            found.append((int(entry.name), argv))
    return found


#: Set in the environment of the pytest process; every process it starts inherits it.
SESSION_MARK = "NSB_SWARM_TEST_SESSION"


#: Helpers Python's multiprocessing starts for the interpreter's life (a LocalCluster's
#: spawned workers leave a resource tracker): they end with pytest, they are no leak.
_INTERPRETER_HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


def leftover_processes(session_pid, *, mark=SESSION_MARK):
    """Live processes started by the test session ``session_pid``, as ``(pid, command line)``.

    A process counts when its parent is ``session_pid``, or when its environment holds
    ``mark=session_pid`` (so an orphaned grandchild, reparented to init, is found too).
    """
    tag = f"{mark}={session_pid}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == session_pid:
            continue
        try:
            stat = (entry / "stat").read_text()
            state, ppid = stat.rsplit(")", 1)[1].split()[:2]
            if state == "Z":
                continue
            ours = int(ppid) == session_pid or tag in (entry / "environ").read_bytes().split(b"\0")
            argv = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if ours and not any(helper in argv for helper in _INTERPRETER_HELPERS):
            found.append((int(entry.name), argv.strip()))
    return found
