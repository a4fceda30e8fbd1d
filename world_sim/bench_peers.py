"""``swarm bench --peers``: IR-SIM (the ``peers`` extra) on the same team sizes, same run.

IR-SIM 2.12 runs headless at our ``dt`` = 0.05 s, differential-drive robots of our
footprint with its own simple ``dash`` behaviour (straight to a goal, no NSB or fuzzy
work), in two worlds (:func:`world_yaml`): ``dash``, the first probe's (every robot across
a circle to the antipodal point and no further, no collision check, 1 m/s), and ``moving``
(every robot shuttles along its own ray, re-targeted when it arrives, collision checks on,
our speed limits: all of them move for the whole window). Each run is a fresh process: the
stepping figure is robot-steps per second of ``env.step`` alone (import and world built
untimed, one untimed step first), the end to end one the child's wall time from spawn to
exit. The compared figures are ratios of
ours (the same bench run) over IR-SIM's: above 1 means this project is ahead.

``python -m world_sim.bench_peers N STEPS WORLD`` is the child (:func:`main`): it builds an
N-robot world, takes one untimed step, then ``STEPS`` timed ones and prints one line of
JSON: ``robot_steps_per_s`` (the time of ``env.step`` alone), ``moving_fraction`` (the share
of robot-steps in which a robot's pose changed) and ``colliding_fraction`` (those in which
IR-SIM flagged it colliding), both measured outside the timer.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from typing import Any

__all__ = ["WORLDS", "available", "child_command", "child_env", "child_result",
           "irsim_robot_steps_per_s", "irsim_run", "main", "shuttle", "world_yaml"]

#: The worlds: ``dash`` is the first probe's (the circle distribution, every robot to the
#: antipodal point and no further, robots pass through each other (no collision check),
#: limits 1 m/s and 3.14 rad/s); ``moving`` keeps every robot moving for the whole window
#: with collision checks on and our limits (see :func:`world_yaml`).
WORLDS = ("dash", "moving")

#: Our footprint and limits (``RobotParams``: radius 0.25 m, wheels 2.2 m/s, half axle
#: 0.1786 m): v up to 2.2 m/s, omega up to 2.2 / 0.1786 rad/s.
RADIUS, V_MAX, OMEGA_MAX = 0.25, 2.2, 2.2 / 0.1786

#: The moving world's shuttle: each robot dashes LEG metres along its own ray and back.
LEG = 10.0


def _world_head(side: float, collision_mode: str) -> str:
    """The YAML of an IR-SIM world ``2 side`` wide around the origin, at our ``dt``, to ``robot:``."""
    return f"""
world:
  height: {side * 2}
  width: {side * 2}
  step_time: 0.05
  sample_time: 0.05
  offset: [{-side}, {-side}]
  collision_mode: '{collision_mode}'
robot:"""


def shuttle(n: int) -> tuple[float, float, list[tuple[float, float, float]]]:
    """The moving world's inner and outer radii and each robot's ray angle and ends.

    Robot ``i`` shuttles on the ray at angle ``2 pi i / n`` between the inner ring and the
    outer one; the inner ring keeps neighbouring rays 1 m apart (four footprints), so the
    paths never cross and no robot is stopped by a collision.
    """
    inner = max(5.0, n * 1.0 / (2.0 * math.pi))
    return inner, inner + LEG, [(2.0 * math.pi * i / n, inner, inner + LEG) for i in range(n)]


def world_yaml(n: int, world: str) -> str:
    """The IR-SIM 2.12 world of ``n`` robots as YAML text.

    ``moving``: the robots start on the outer ring facing the centre and dash to their
    inner end, then back, re-targeted by :func:`main` when they arrive (IR-SIM's
    ``arrive_flag``); ``collision_mode: 'stop'``, so IR-SIM tests every pair its geometry
    tree proposes at every step; our footprint and speed limits; differential drive.
    """
    if world == "dash":
        side = max(20.0, (n ** 0.5) * 2.0)
        return _world_head(side, "unobstructed") + f"""
  - number: {n}
    distribution: {{name: 'circle', radius: {side * 0.8}, center: [0, 0]}}
    kinematics: {{name: 'diff'}}
    shape: {{name: 'circle', radius: 0.25}}
    behavior: {{name: 'dash'}}
    vel_min: [-1, -3.14]
    vel_max: [1, 3.14]
"""
    if world != "moving":
        raise ValueError(f"unknown IR-SIM world {world!r}: one of {', '.join(WORLDS)}")
    _, outer, rays = shuttle(n)
    side = outer + 2.0
    states = [[round(r1 * math.cos(a), 4), round(r1 * math.sin(a), 4), round(a + math.pi, 4)]
              for a, _, r1 in rays]
    goals = [[round(r0 * math.cos(a), 4), round(r0 * math.sin(a), 4), round(a + math.pi, 4)]
             for a, r0, _ in rays]
    return _world_head(side, "stop") + f"""
  - number: {n}
    distribution: {{name: 'manual'}}
    state: {json.dumps(states)}
    goal: {json.dumps(goals)}
    kinematics: {{name: 'diff'}}
    shape: {{name: 'circle', radius: {RADIUS}}}
    behavior: {{name: 'dash'}}
    vel_min: [{-V_MAX}, {-OMEGA_MAX:.4f}]
    vel_max: [{V_MAX}, {OMEGA_MAX:.4f}]
"""


def main(argv: list[str] | None = None) -> None:
    """The child (``python -m world_sim.bench_peers N STEPS WORLD``): build, step, print JSON."""
    import tempfile

    import irsim
    import numpy as np

    args = sys.argv[1:] if argv is None else argv
    n, steps, world = int(args[0]), int(args[1]), args[2]
    text = world_yaml(n, world)
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        f.write(text)
    try:
        env = irsim.make(f.name, headless=True, log_level="ERROR")
    finally:
        os.unlink(f.name)
    robots = env.robot_list
    if len(robots) != n:
        raise RuntimeError(f"IR-SIM built {len(robots)} robots, not {n}")
    ends = ([[r.state[0, 0], r.state[1, 0], r.state[2, 0]] for r in robots],
            [list(map(float, np.asarray(r.goal).ravel()[:3])) for r in robots])

    def retarget() -> None:
        if world != "moving":
            return
        for i, r in enumerate(robots):
            if r.arrive_flag:  # at one end: to the other one
                at_start = math.hypot(r.state[0, 0] - ends[0][i][0], r.state[1, 0] - ends[0][i][1]) < 1.0
                r.set_goal(ends[1][i] if at_start else ends[0][i])
                r.arrive_flag = False

    def poses() -> np.ndarray:
        return np.array([r.state[:3, 0] for r in robots], dtype=float)

    env.step()
    retarget()
    prev, moved, hit, spent = poses(), 0, 0, 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        env.step()
        spent += time.perf_counter() - t0
        retarget()
        cur = poses()
        d = np.abs(cur - prev)
        moved += int(((d[:, 0] + d[:, 1] > 1e-4) | (d[:, 2] > 1e-4)).sum())
        hit += sum(bool(r.collision) for r in robots)
        prev = cur
    print(json.dumps({"robot_steps_per_s": n * steps / spent, "moving_fraction": moved / (n * steps),
                      "colliding_fraction": hit / (n * steps)}))




def available() -> bool:
    """Whether IR-SIM is installed (``pip install 'nsb-swarm[peers]'``)."""
    import importlib.util

    return importlib.util.find_spec("irsim") is not None


def irsim_run(n: int, steps: int, world: str = "dash", *, timeout: float = 3600.0) -> dict[str, Any]:
    """One IR-SIM child of ``n`` robots, ``steps`` timed steps (after one untimed) in ``world``.

    Returns the probe's ``robot_steps_per_s``, ``moving_fraction`` and
    ``colliding_fraction``, and ``e2e_s``, the
    child's wall time from spawn to exit (interpreter, IR-SIM's import, the world, the
    ``steps + 1`` steps).
    """
    t0 = time.perf_counter()
    done = subprocess.run(child_command(n, steps, world), capture_output=True, text=True,
                          timeout=timeout, check=False, env=child_env())
    wall = time.perf_counter() - t0
    out = child_result(n, world, done.returncode, done.stdout, done.stderr)
    out["e2e_s"] = wall
    return out


def child_command(n: int, steps: int, world: str) -> list[str]:
    """The command of one IR-SIM child (:func:`main`), for a caller that times it itself."""
    return [sys.executable, "-m", "world_sim.bench_peers", str(n), str(steps), world]


def child_env() -> dict[str, str]:
    """The IR-SIM child's environment: this one, matplotlib without a display."""
    return {**os.environ, "MPLBACKEND": "Agg"}


def child_result(n: int, world: str, code: int, stdout: str, stderr: str) -> dict[str, Any]:
    """The IR-SIM child's JSON line, or a RuntimeError with its last error line."""
    lines = stdout.strip().splitlines()
    if code != 0 or not lines:
        tail = (stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"IR-SIM with {n} robots ({world}) failed: {tail}")
    out: dict[str, Any] = json.loads(lines[-1])
    return out


def irsim_robot_steps_per_s(n: int, steps: int, world: str = "dash", *,
                            timeout: float = 3600.0) -> float:
    """IR-SIM's robot-steps per second with ``n`` robots over ``steps`` steps (child process)."""
    return float(irsim_run(n, steps, world, timeout=timeout)["robot_steps_per_s"])


if __name__ == "__main__":
    main()
