"""``swarm bench --peers``: IR-SIM (the ``peers`` extra) on the same team sizes, same run.

IR-SIM 2.12 runs headless with its own simple ``dash`` behaviour (straight to a goal, no
NSB or fuzzy work), differential-drive robots of our footprint on a circle, at our
``dt`` = 0.05 s. Each size runs in a fresh process (its import of matplotlib and shapely is
not timed; one untimed step first). The figure is robot-steps per second, and the compared
figure is the ratio of ours (``sim_robot_steps_per_s_N`` of the same bench run) to IR-SIM's:
above 1 means this project is ahead.
"""

from __future__ import annotations

import os
import subprocess
import sys

__all__ = ["PROBE", "available", "irsim_robot_steps_per_s"]

#: The child: build an N-robot world from a YAML text, step it, print robot-steps/s.
PROBE = r"""
import os, sys, tempfile, time
n, steps = int(sys.argv[1]), int(sys.argv[2])
import irsim
side = max(20.0, (n ** 0.5) * 2.0)
world = f'''
world:
  height: {side * 2}
  width: {side * 2}
  step_time: 0.05
  sample_time: 0.05
  offset: [{-side}, {-side}]
  collision_mode: 'unobstructed'
robot:
  - number: {n}
    distribution: {{name: 'circle', radius: {side * 0.8}, center: [0, 0]}}
    kinematics: {{name: 'diff'}}
    shape: {{name: 'circle', radius: 0.25}}
    behavior: {{name: 'dash'}}
    vel_min: [-1, -3.14]
    vel_max: [1, 3.14]
'''
with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
    f.write(world)
try:
    env = irsim.make(f.name, headless=True, log_level="ERROR")
    env.step()
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step()
    print(n * steps / (time.perf_counter() - t0))
finally:
    os.unlink(f.name)
"""


def available() -> bool:
    """Whether IR-SIM is installed (``pip install 'nsb-swarm[peers]'``)."""
    import importlib.util

    return importlib.util.find_spec("irsim") is not None


def irsim_robot_steps_per_s(n: int, steps: int, *, timeout: float = 3600.0) -> float:
    """IR-SIM's robot-steps per second with ``n`` robots over ``steps`` steps (child process)."""
    done = subprocess.run([sys.executable, "-c", PROBE, str(n), str(steps)], capture_output=True,
                          text=True, timeout=timeout, check=False,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    words = done.stdout.split()
    if done.returncode != 0 or not words:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"IR-SIM with {n} robots failed: {tail}")
    return float(words[-1])

