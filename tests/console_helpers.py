"""Helpers of the console and recording tests: a console process and its frames."""

import json
import sys
import urllib.request
from pathlib import Path

from prockit import Served

SWARM = str(Path(sys.executable).parent / "swarm")
CHROMIUM = "/usr/bin/chromium"
#: Flags of a headless Chromium that talks to nothing but the page under test.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


class ConsoleProcess(Served):
    """``swarm console`` as a real process on port 0; ``url`` once it listens."""

    def __init__(self, endpoint, team, *extra, timeout=90.0):
        super().__init__(
            [SWARM, "console", "--connect", endpoint, "--team", team, "--port", "0", *extra],
            prefix=("console: http://", "console: https://"), timeout=timeout)
        #: The URL the console printed (with ``?token=``); ``base`` without the query.
        self.base, _, query = self.url.partition("?")
        self.token = query.removeprefix("token=")
        self.origin = self.base.rstrip("/")

    def frame(self):
        with urllib.request.urlopen(f"{self.base}api/frame?token={self.token}", timeout=10) as r:
            return json.loads(r.read())

    def stats(self):
        with urllib.request.urlopen(f"{self.base}api/stats?token={self.token}", timeout=10) as r:
            return json.loads(r.read())
