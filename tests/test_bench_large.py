"""The full bench's large-team figures: a child process per run, RTF and peak RSS (VmHWM)."""

import pytest

from swarm_agent.bench import suite as bench
from swarm_agent.bench.child import Child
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
    """``swarm bench --peers``: IR-SIM per team size and world, and ours over it, interleaved.

    IR-SIM's child and our end-to-end child are replaced by stand-ins that record their
    calls, so this runs without either; ``test_irsim_probe_runs`` below and
    tests/test_bench_honest.py run the real ones.
    """
    calls = []

    def fake_irsim(n, steps, world):
        calls.append(("irsim", n, steps, world))
        rate = 1000.0 * n * (2.0 if world == "moving" else 1.0)
        return {"robot_steps_per_s": rate, "moving_fraction": 1.0, "colliding_fraction": 0.0,
                "e2e_s": 4.0 if world == "moving" else 2.0, "cpu_s": 3.0}

    def fake_run(args, *, compiled=False, env=None):
        n, d = int(args[2]), float(args[4])
        calls.append(("ours", n, round(d, 6), compiled))
        return Child("", "", 0, 0.5 if compiled else 1.0, 100.0, 0.25 if compiled else 1.5)

    def fake_warm(n, duration, *, compiled=False, env=None):
        calls.append(("warm", n, round(duration, 6), compiled))
        return 0.1

    monkeypatch.setattr(bench, "_irsim_child", fake_irsim)
    monkeypatch.setattr(bench, "sim_e2e_run", fake_run)
    monkeypatch.setattr(bench, "sim_e2e_wall", fake_warm)
    monkeypatch.setattr(bench.jit, "available", lambda: True)
    res = bench._peers(True, {"sim_robot_steps_per_s_21": [42000.0, 40000.0, 44000.0]})
    # 20,000 robot-steps (20-600 steps); each size: an untimed --jit run that compiles, the
    # dash world's pair, then the moving world's rounds, IR-SIM's child before each of ours
    want = []
    for n, s in ((21, 600), (100, 200), (1000, 20)):
        want += [("warm", n, 0.1, True), ("irsim", n, s, "dash"), ("ours", n, s * 0.05, False)]
        for _ in range(bench.PEER_ROUNDS[True]):
            for mode in (False, True):
                want += [("irsim", n, s, "moving"), ("ours", n, s * 0.05, mode)]
    assert calls == [c if c[0] != "ours" else (c[0], c[1], round(c[2], 6), c[3]) for c in want]
    assert res["peer_irsim_robot_steps_per_s_21"] == [21000.0]
    assert res["peer_ratio_21"] == [2.0]  # the median of ours over IR-SIM's
    assert res["peer_irsim_moving_robot_steps_per_s_21"] == [42000.0]
    assert res["peer_ratio_moving_21"] == [1.0]
    assert res["peer_ratio_e2e_100"] == [2.0]  # IR-SIM's wall over ours, same steps
    assert res["peer_ratio_moving_e2e_1000_jit"] == [8.0, 8.0]  # one a round
    assert res["peer_ratio_moving_e2e_1000"] == [4.0, 4.0]
    assert res["peer_ratio_moving_e2e_cpu_1000"] == [2.0, 2.0]  # CPU: 3 s over 1.5 s
    assert res["peer_ratio_moving_e2e_cpu_21_jit"] == [12.0, 12.0]
    assert res["peer_ours_moving_e2e_cpu_s_100_jit"] == [0.25, 0.25]
    assert res["peer_irsim_moving_e2e_cpu_s_100"] == [3.0] * 4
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


@pytest.mark.slow  # loads (or compiles) the compiled step: the slow tier
def test_step_probe_times_the_compiled_world_step(capsys):
    """``python -m swarm_agent.bench.probe_step``: CPU a robot of each part, least <= median."""
    if not jit.available():
        pytest.skip("needs numba (the jit extra)")
    import json

    from swarm_agent.bench import probe_step

    out = probe_step.main(["300", "1", "2"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == out
    assert (out["n"], out["threads"], out["reps"]) == (300, 1, 2)
    for key in ("grid_us", "step_grid_us", "step_given_us"):
        least, median = out[key]
        assert 0.0 <= least <= median < 1e4, (key, out[key])
    assert out["step_grid_us"][0] > 0.0  # 300 robots' step takes measurable CPU
    with pytest.raises(SystemExit):
        probe_step.main(["1"])
