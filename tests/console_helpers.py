"""Helpers of the console and recording tests: a console process and its frames."""

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

SWARM = str(Path(sys.executable).parent / "swarm")
CHROMIUM = "/usr/bin/chromium"
#: Flags of a headless Chromium that talks to nothing but the page under test.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


class ConsoleProcess:
    """``swarm console`` as a real process on port 0; ``url`` once it listens."""

    def __init__(self, endpoint, team, *extra, timeout=90.0):
        self.proc = subprocess.Popen(
            [SWARM, "console", "--connect", endpoint, "--team", team, "--port", "0", *extra],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, start_new_session=True)
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.output: list[str] = []
        self._pump_thread = threading.Thread(target=self._pump, daemon=True)
        self._pump_thread.start()
        #: The URL the console printed (with ``?token=``); ``base`` without the query.
        self.url = self._wait_url(timeout)
        self.base, _, query = self.url.partition("?")
        self.token = query.removeprefix("token=")
        self.origin = self.base.rstrip("/")

    def _pump(self):
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)

    def _wait_url(self, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if line.startswith(("console: http://", "console: https://")):
                return line.split()[1]
        self.close()
        raise RuntimeError(f"console did not start: {''.join(self.output)[-2000:]}")

    def frame(self):
        with urllib.request.urlopen(f"{self.base}api/frame?token={self.token}", timeout=10) as r:
            return json.loads(r.read())

    def stats(self):
        with urllib.request.urlopen(f"{self.base}api/stats?token={self.token}", timeout=10) as r:
            return json.loads(r.read())

    def close(self):
        """SIGTERM (the console tears down any team it started), SIGKILL after 20 s."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._pump_thread.join(timeout=10)  # EOF once the process is gone
        self.proc.stdout.close()


def wait_until(predicate, *, timeout, what, poll=0.1):
    """Poll a condition, bounded; for conditions no message announces."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)
