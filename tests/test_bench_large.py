"""The full bench's large-team figures: a child process per run, RTF and peak RSS (VmHWM)."""

import pytest

from swarm_agent.bench import suite as bench
from swarm_agent.core import jit


def test_large_runs_report_rtf_peak_rss_and_scaling(monkeypatch):
    # A small stand-in for the 10,000-robot case (same code path: a child process streaming
    # into the columnar log); the real sizes run in `swarm bench` without --quick only.
    monkeypatch.setattr(bench, "_LARGE_CASES", ((10000 // 25, None, ("0",)),))
    monkeypatch.setattr(bench, "_SIM_CASES", {**bench._SIM_CASES,
                                              False: ((21, 1.0, 1), (100, 1.0, 1), (40, 0.5, 1))})
    res = bench._sim_large(0.25, {"sim_wall_s_40": [0.1]})
    assert res["sim_duration_s_400"] == [0.25]
    assert res["sim_rtf_400"][0] > 0.0
    assert 30.0 < res["sim_peak_rss_mb_400"][0] < 4000.0  # a Python with numpy and scipy
    assert res["sim_robot_steps_per_s_400"][0] == 400 * 6 / res["sim_wall_s_400"][0]


def test_the_guard_reads_the_new_keys_the_right_way_round():
    ref = {"sim_rtf_10000": 1.0, "sim_scaling_10000_over_1000": 10.0,
           "sim_peak_rss_mb_10000": 1000.0}
    ok = {"sim_rtf_10000": 0.5, "sim_scaling_10000_over_1000": 25.0,
          "sim_peak_rss_mb_10000": 2500.0}
    assert bench.check(ok, ref) == []
    bad = {"sim_rtf_10000": 0.3, "sim_scaling_10000_over_1000": 31.0,
           "sim_peak_rss_mb_10000": 3100.0}
    assert len(bench.check(bad, ref)) == 3


def test_peers_reports_irsim_and_our_ratio_on_the_bench_sizes(monkeypatch):
    """``swarm bench --peers``: IR-SIM per team size and world, and ours over it.

    IR-SIM itself (the optional ``peers`` extra) and our end-to-end child are replaced by
    stand-ins that record their calls, so this runs without either; ``test_irsim_probe_runs``
    below and tests/test_bench_honest.py run the real ones.
    """
    import world_sim.bench_peers as peers

    calls, ours = [], []

    def fake(n, steps, world):
        calls.append((n, steps, world))
        rate = 1000.0 * n * (2.0 if world == "moving" else 1.0)
        return {"robot_steps_per_s": rate, "moving_fraction": 1.0, "colliding_fraction": 0.0,
                "e2e_s": 4.0 if world == "moving" else 2.0}

    def fake_e2e(n, duration, *, compiled=False, env=None):
        ours.append((n, duration, compiled))
        return 0.5 if compiled else 1.0

    monkeypatch.setattr(peers, "irsim_run", fake)
    monkeypatch.setattr(bench, "sim_e2e_wall", fake_e2e)
    monkeypatch.setattr(bench.jit, "available", lambda: True)
    res = bench._peers(True, {"sim_robot_steps_per_s_21": [42000.0, 40000.0, 44000.0]})
    # 20,000 robot-steps, 20-600 steps, each size in both worlds
    assert calls == [(n, s, w) for n, s in ((21, 600), (100, 200), (1000, 20))
                     for w in ("dash", "moving")]
    # each size: numpy, an untimed --jit run that compiles, then the timed --jit run
    assert [(n, round(d, 6), c) for n, d, c in ours] == [
        (21, 30.0, False), (21, 0.1, True), (21, 30.0, True),
        (100, 10.0, False), (100, 0.1, True), (100, 10.0, True),
        (1000, 1.0, False), (1000, 0.1, True), (1000, 1.0, True)]
    assert res["peer_irsim_robot_steps_per_s_21"] == [21000.0]
    assert res["peer_ratio_21"] == [2.0]  # the median of ours over IR-SIM's
    assert res["peer_irsim_moving_robot_steps_per_s_21"] == [42000.0]
    assert res["peer_ratio_moving_21"] == [1.0]
    assert res["peer_ratio_e2e_100"] == [2.0]  # IR-SIM's wall over ours, same steps
    assert res["peer_ratio_moving_e2e_1000_jit"] == [8.0]
    assert res["peer_irsim_moving_in_motion_1000"] == [1.0]
    assert "peer_ratio_100" not in res  # no figure of ours for 100: no stepping ratio


def test_irsim_probe_runs():
    import pytest

    pytest.importorskip("irsim")
    import world_sim.bench_peers as peers

    assert peers.irsim_robot_steps_per_s(5, 20) > 0.0


@pytest.mark.slow
def test_huge_runs_report_loop_end_to_end_rss_and_cpu():
    """_sim_huge's code path on small stand-ins (the real sizes: swarm bench, full)."""
    if not jit.available():
        pytest.skip("needs numba (the jit extra)")
    res = bench._sim_huge(big=(300, ("S2", "--robots", "300"), 0.1),
                          e2e=(200, ("S2", "--robots", "200"), 0.5))
    assert res["sim_robot_steps_per_s_300_jit"][0] == 300 * 3 / res["sim_wall_s_300_jit"][0]
    for key in ("sim_peak_rss_mb_300_jit", "sim_peak_rss_mb_300_jit_e2e",
                "sim_peak_rss_mb_200_jit_e2e"):
        assert 30.0 < res[key][0] < 4000.0, key  # a Python with numpy and numba
    for key in ("sim_cpu_s_300_jit", "sim_cpu_s_300_jit_e2e", "sim_cpu_s_200_jit_e2e"):
        assert res[key][0] > 0.1, key
    assert res["sim_rtf_200_jit_e2e"][0] == 0.5 / res["sim_wall_s_200_jit_e2e"][0]
    assert res["sim_duration_s_200_jit_e2e"] == [0.5]
