"""Honest figures (issue 31): the end-to-end runs of ``swarm bench`` and the moving IR-SIM world.

Real child processes: ``swarm sim S2 --no-figures`` to its ``summary.json``, and (with the
optional ``peers`` extra only) IR-SIM's probe on its moving world.
"""

import math

import pytest

from swarm_agent.bench import suite as bench
from swarm_agent.core import RobotParams
from world_sim import bench_peers as probe


def test_the_quick_path_reports_the_end_to_end_figures(monkeypatch):
    # the quick case shortened to 1 s of S2; numpy only, so that no compilation is timed here
    monkeypatch.setattr(bench, "_E2E_CASES", {**bench._E2E_CASES, True: (21, 1.0, 1)})
    monkeypatch.setattr(bench.jit, "available", lambda: False)
    res = bench._sim_e2e(True)
    assert res["sim_duration_s_21_e2e"] == [1.0]
    (wall,) = res["sim_wall_s_21_e2e"]
    assert 0.05 < wall < 600.0  # a Python start-up at least
    assert res["sim_rtf_21_e2e"] == [1.0 / wall]
    assert "sim_rtf_21_jit_e2e" not in res


def test_a_failing_command_is_an_error_not_a_figure():
    with pytest.raises(RuntimeError, match="swarm sim S2 --robots 0 --duration 1 failed"):
        bench.sim_e2e_wall(0, 1.0)


def test_the_moving_world_has_our_footprint_limits_and_paths_that_never_cross():
    r = RobotParams()
    assert r.radius == probe.RADIUS
    assert r.wheel_max_speed == probe.V_MAX
    assert math.isclose(probe.OMEGA_MAX, r.wheel_max_speed / r.half_axle, rel_tol=1e-12)
    for n in (21, 100, 1000):
        inner, outer, rays = probe.shuttle(n)
        assert len(rays) == n
        assert outer - inner == probe.LEG
        # neighbouring rays' inner ends (the closest points of two paths) 4 radii apart or more
        gap = 2.0 * inner * math.sin(math.pi / n)
        assert gap >= 3.9 * probe.RADIUS
    text = probe.world_yaml(21, "moving")
    assert "collision_mode: 'stop'" in text
    assert "radius: 0.25" in text
    assert f"vel_max: [2.2, {probe.OMEGA_MAX:.4f}]" in text
    with pytest.raises(ValueError, match="unknown IR-SIM world"):
        probe.world_yaml(21, "nowhere")


def test_irsim_builds_the_moving_world_and_every_robot_keeps_moving():
    pytest.importorskip("irsim")
    from world_sim import bench_peers

    # 200 steps (10 s): every robot reaches its inner end (10 m at 2.2 m/s) and turns back
    got = bench_peers.irsim_run(12, 200, "moving")
    assert got["robot_steps_per_s"] > 0.0
    assert got["moving_fraction"] == pytest.approx(1.0, abs=0.02)
    assert got["colliding_fraction"] == 0.0
    assert got["e2e_s"] > 0.0
