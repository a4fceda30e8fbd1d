"""The console in a real headless Chromium (Debian's), on a real team of OS processes.

The page is driven with Playwright against ``/usr/bin/chromium`` (no browser download).
The team is started from the page's own Start button: a shape server, agents and a
world-sim as real processes on a real router on loopback.
"""

import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import pytest
from console_helpers import CHROMIUM, CHROMIUM_ARGS, ConsoleProcess
from prockit import wait_until

from swarm_agent.bus import keys, schema
from swarm_agent.bus.session import embedded_router

pytestmark = pytest.mark.zenoh

ROBOTS = 4
TEAM = "web"
STARTUP_S = 150.0  # a team's start-up on a loaded 2-core machine


def _chromium():
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{CHROMIUM} is missing: .ci/run installs Debian's chromium")
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")


def _reply(page, op, n_before, timeout_s):
    """Wait for the page's reply to control ``op`` and return it."""
    page.wait_for_function("([n]) => window.consoleReplies.length > n", arg=[n_before],
                           timeout=timeout_s * 1e3)
    got = page.evaluate("window.consoleReplies[window.consoleReplies.length - 1]")
    assert got["op"] == op, got
    return got


def _markers(page):
    return page.evaluate("""() => Array.from(document.querySelectorAll('#robots g.robot')).map(
        g => ({id: +g.dataset.id, x: +g.dataset.x, y: +g.dataset.y, cls: g.getAttribute('class')}))""")


def _slots(page):
    return page.evaluate("""() => Object.fromEntries(Array.from(
        document.querySelectorAll('#slots circle')).map(c => [c.dataset.id, [+c.dataset.x, +c.dataset.y]]))""")


def test_console_in_chromium_start_reshape_estop_stop(tmp_path):
    _chromium()
    from playwright.sync_api import sync_playwright

    cmds: list[tuple[float, int, tuple[float, float]]] = []
    lock = threading.Lock()

    def on_cmd(sample):
        c = schema.decode_cmd(sample.payload.to_bytes())
        with lock:
            cmds.append((time.monotonic(), c.id, c.wheels))

    with embedded_router() as router:
        sub = router.session.declare_subscriber(keys.robot_wildcard(TEAM, "cmd"), on_cmd)
        profile = tempfile.mkdtemp(prefix="chromium-profile-", dir=tmp_path)
        console = ConsoleProcess(router.endpoint, TEAM, "--scenario", "S2", "--robots",
                                 str(ROBOTS))
        try:
            with sync_playwright() as pw:
                ctx = pw.chromium.launch_persistent_context(
                    profile, executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True,
                    viewport={"width": 1280, "height": 800})
                try:
                    page = ctx.new_page()
                    page.goto(console.url)
                    page.wait_for_function("window.consoleFrames > 0", timeout=30e3)

                    # Start a real team from the page.
                    page.click("#start")
                    got = _reply(page, "start", 0, STARTUP_S)
                    assert got["ok"], got["message"]
                    page.wait_for_function(
                        "(n) => { const g = document.querySelectorAll('#robots g.robot'); "
                        "return g.length === n && Array.from(g).every(e => e.dataset.x); }",
                        arg=ROBOTS, timeout=60e3)
                    first = {m["id"]: (m["x"], m["y"]) for m in _markers(page)}
                    assert sorted(first) == list(range(ROBOTS))

                    def moved():
                        now = {m["id"]: (m["x"], m["y"]) for m in _markers(page)}
                        return all(abs(now[i][0] - first[i][0]) + abs(now[i][1] - first[i][1])
                                   > 0.05 for i in range(ROBOTS))

                    wait_until(moved, timeout=60, what="every robot marker to move")
                    page.wait_for_function(
                        "Array.from(document.querySelectorAll('#robots g.robot')).every("
                        "g => g.classList.contains('alive'))", timeout=30e3)

                    # Reshape from the page's form; robot 0's slot sits at (a, 0) at phi = 0.
                    before_all = _slots(page)
                    before = before_all["0"]
                    assert abs(before[0] - 5.0) > 1.0  # S2's a is near 10 m here
                    page.fill("#shape-form input[name=a]", "5")
                    page.fill("#shape-form input[name=b]", "6")
                    page.fill("#shape-form input[name=ramp_s]", "0")
                    page.click("#shape-apply")
                    got = _reply(page, "shape", 1, 30)
                    assert got["ok"], got["message"]
                    wait_until(lambda: abs(_slots(page)["0"][0] - 5.0) < 0.05, timeout=30,
                               what="robot 0's slot to move to x = 5 m")

                    def every_slot_moved():  # each robot's slot comes with its own state
                        now = _slots(page)
                        return all(abs(now[str(i)][0] - before_all[str(i)][0]) + abs(
                            now[str(i)][1] - before_all[str(i)][1]) > 0.5 for i in range(ROBOTS))

                    wait_until(every_slot_moved, timeout=30, what="every robot's slot to move")
                    wait_until(lambda: page.evaluate(
                        "window.consoleFrame.shape.a") == 5.0, timeout=10, what="a = 5 shown")
                    shot = tmp_path / "console.png"
                    page.screenshot(path=str(shot))
                    assert shot.stat().st_size > 10_000
                    artifacts = os.environ.get("SWARM_ARTIFACTS")
                    if artifacts:
                        Path(artifacts).mkdir(parents=True, exist_ok=True)
                        shutil.copy(shot, Path(artifacts) / "console.png")

                    # Emergency stop: every agent acknowledges, every wheel command is zero.
                    with lock:
                        assert max(abs(v) for _, _, w in cmds for v in w) > 0.01
                    page.click("#estop")
                    got = _reply(page, "estop", 2, 60)
                    assert got["ok"], got["message"]
                    assert got["message"] == f"stop engaged: {ROBOTS} of {ROBOTS} agents acknowledged"
                    acked = time.monotonic()

                    def after():
                        with lock:
                            return [(i, w) for t, i, w in cmds if t > acked]

                    wait_until(lambda: len(after()) >= 4 * ROBOTS, timeout=60,
                               what="commands after the stop")
                    assert {i for i, _ in after()} == set(range(ROBOTS))
                    assert all(w == (0.0, 0.0) for _, w in after())
                    page.wait_for_function(
                        "window.consoleFrame.estop && window.consoleFrame.robots.every("
                        "r => r.wheels[0] === 0 && r.wheels[1] === 0)", timeout=30e3)
                    assert page.inner_text("#estop-state") == "E-STOP ENGAGED"
                    page.screenshot(path=str(tmp_path / "console-estop.png"))

                    # Stop the team from the page: its processes go, the markers turn lost.
                    page.click("#stop-team")
                    got = _reply(page, "stop_team", 3, 60)
                    assert got["ok"], got["message"]
                    page.wait_for_function(
                        "window.consoleFrame.processes.agents === 0 && "
                        "window.consoleFrame.robots.every(r => !r.alive && r.stale)",
                        timeout=30e3)
                    page.wait_for_function(  # drawn on the next animation frame
                        "Array.from(document.querySelectorAll('#robots g.robot')).every("
                        "g => g.classList.contains('lost'))", timeout=30e3)
                finally:
                    ctx.close()
        finally:
            console.close()
            sub.undeclare()
    assert console.proc.returncode == 0, "".join(console.output)[-2000:]
