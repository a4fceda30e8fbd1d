"""Console benchmark: a team's traffic replayed at 10 Hz into the console and a Chromium.

For each team size, an in-process run (``world_sim.engine.simulate``, ``dt`` = 0.1 s) is
exported to MCAP and replayed in real time onto a router on loopback (every robot's state
and command at 10 Hz, as a real team sends them). A real ``swarm console`` process
watches it and a headless Chromium (``/usr/bin/chromium``, driven by Playwright) shows
the page. Printed per size: messages the replay sent per second, frames the console
built and sent per second, the frame's size and build time, frames the browser drew per
second and its JavaScript render time. It also saves a screenshot per size.

Run with ``python -m swarm_agent.console.bench [--sizes 21,100] [--shots DIR]``; it needs
the ``test`` extra (Playwright) and Debian's chromium.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

from swarm_agent.bus.session import embedded_router
from swarm_agent.core import ControllerParams, RobotParams, get_scenario
from world_sim.engine import simulate
from world_sim.rundir import write_run_dir
from world_sim.summary import summarize

CHROMIUM = "/usr/bin/chromium"
_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _run_dir(robots: int, duration: float, out: Path) -> Path:
    sc, params, robot = get_scenario("S2"), ControllerParams(gains="fixed"), RobotParams()
    log = simulate(sc, robots=robots, duration=duration, dt=0.1, seed=0, params=params,
                   robot=robot, rulebase=None)
    summary = summarize(log, scenario=sc, robots=robots, duration=duration, dt=0.1, seed=0,
                        params=params, robot=robot)
    return write_run_dir(out, log, summary, figures=False, gif=False)


def _get(url: str) -> dict[str, Any]:
    with urllib.request.urlopen(url, timeout=10) as r:
        data: dict[str, Any] = json.loads(r.read())
    return data


def _console(endpoint: str, team: str) -> tuple[subprocess.Popen[str], str]:
    swarm = str(Path(sys.executable).parent / "swarm")
    proc = subprocess.Popen([swarm, "console", "--connect", endpoint, "--team", team,
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    lines: queue.SimpleQueue[str] = queue.SimpleQueue()
    def pump() -> None:
        for line in proc.stdout or ():
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        if line.startswith("console: http://"):
            return proc, line.split()[1]
    os.killpg(proc.pid, signal.SIGKILL)
    raise RuntimeError("console did not start")


def bench(robots: int, *, duration: float, window_s: float, shots: Path | None) -> dict[str, Any]:
    """Measure one team size; returns the figures."""
    from playwright.sync_api import sync_playwright

    from swarm_agent.record import export_run_dir, replay_recording

    with tempfile.TemporaryDirectory(prefix="console-bench-") as tmp:
        run = _run_dir(robots, duration, Path(tmp) / "run")
        mcap = Path(tmp) / "run.mcap"
        export_run_dir(run, mcap, team="bench")
        with embedded_router() as router:
            proc, url = _console(router.endpoint, "bench")
            stop = threading.Event()
            sent: list[int] = []
            replay = threading.Thread(target=lambda: sent.append(replay_recording(
                mcap, router.endpoint, team="bench", speed=1.0, stop=stop)))
            try:
                with sync_playwright() as pw:
                    ctx = pw.chromium.launch_persistent_context(
                        str(Path(tmp) / "profile"), executable_path=CHROMIUM, args=_ARGS,
                        headless=True, viewport={"width": 1280, "height": 800})
                    page = ctx.new_page()
                    page.goto(url)
                    page.wait_for_function("window.consoleFrames > 0", timeout=30e3)
                    replay.start()
                    page.wait_for_function(
                        f"window.consoleFrame.robots.length === {robots}", timeout=60e3)
                    time.sleep(2.0)  # past the first frames: measure the steady state
                    base, query = url.split("?", 1)  # the page's URL carries ?token=
                    s0, b0 = _get(f"{base}api/stats?{query}"), page.evaluate(
                        "[window.consoleFrames, window.consoleDrawn, performance.now()]")
                    k0 = _get(f"{base}api/frame?{query}")["k"]
                    time.sleep(window_s)
                    s1, b1 = _get(f"{base}api/stats?{query}"), page.evaluate(
                        "[window.consoleFrames, window.consoleDrawn, performance.now()]")
                    k1 = _get(f"{base}api/frame?{query}")["k"]
                    render = np.array(page.evaluate("window.consoleRenderMs"))
                    if shots is not None:
                        shots.mkdir(parents=True, exist_ok=True)
                        page.screenshot(path=str(shots / f"console-{robots}.png"))
                    ctx.close()
            finally:
                stop.set()
                if replay.is_alive():
                    replay.join(timeout=30)
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=30)
    wall = (b1[2] - b0[2]) / 1e3
    built = s1["frames_built"] - s0["frames_built"]
    return {
        "robots": robots, "window_s": round(wall, 2),
        "team_ticks_per_s": round((k1 - k0) / wall, 2),
        "console_frames_per_s": round(built / wall, 2),
        "frame_kB": round(s1["frame_bytes"] / 1e3, 1),
        "build_ms_mean": round((s1["build_ms_sum"] - s0["build_ms_sum"]) / max(built, 1), 2),
        "build_ms_max": round(s1["build_ms_max"], 2),
        "browser_frames_per_s": round((b1[0] - b0[0]) / wall, 2),
        "browser_drawn_per_s": round((b1[1] - b0[1]) / wall, 2),
        "render_ms_p50": round(float(np.percentile(render, 50)), 2),
        "render_ms_p99": round(float(np.percentile(render, 99)), 2),
    }


def main() -> None:
    """Print the figures of each size as one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="21,100")
    ap.add_argument("--duration", type=float, default=40.0, help="replayed run length, s")
    ap.add_argument("--window", type=float, default=15.0, help="measuring window, s")
    ap.add_argument("--shots", type=Path, default=None, help="save a screenshot per size here")
    a = ap.parse_args()
    print(f"# {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; console at most 10 fps",
          flush=True)
    for n in (int(x) for x in a.sizes.split(",")):
        print(json.dumps(bench(n, duration=a.duration, window_s=a.window, shots=a.shots)),
              flush=True)


if __name__ == "__main__":
    main()
